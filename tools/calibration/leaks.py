"""Polarizer leaks per camera from the fixture under ``full`` in both states.

The separator's model (``nodes/separator/separate.py``):
cross = D/2 + e S, parallel = (1/2 + d) D + S. On a chrome ball D = 0, so
the specular leak e = cross / parallel; on the white diffuse ball S = 0, so
the diffuse leak d = (parallel - cross) / (2 cross). Each is the median over
the ball's well-lit pixels (away from the limb, above a tenth of the
brightest), with the spread between its quartiles as the uncertainty.
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.colour import channel_mean

from .fixture import CameraGeometry, ball_pixels
from .frames import CalibrationError

MAX_VIEW_DEG = 60.0


def _ball_values(img: np.ndarray, ball) -> np.ndarray:
    grey = channel_mean(img) if img.ndim == 3 else img
    use = ball.cos_view > np.cos(np.radians(MAX_VIEW_DEG))
    return grey.reshape(-1)[ball.index[use]].astype(np.float64)


def leaks_of(cross: np.ndarray, parallel: np.ndarray, cam: CameraGeometry, chrome: list[tuple], diffuse: tuple
             ) -> dict:
    """``{specular_leak, diffuse_leak, ...}`` of one camera (module docstring)."""
    out = {}
    ratios = []
    for center, radius in chrome:
        b = ball_pixels(cam, center, radius)
        c, p = _ball_values(cross, b), _ball_values(parallel, b)
        bright = p > 0.1 * p.max() if p.size and p.max() > 0 else np.zeros(p.shape, bool)
        ratios.append(c[bright] / p[bright])
    r = np.concatenate(ratios) if ratios else np.array([])
    if r.size < 20:
        raise CalibrationError(f"camera {cam.name}: too few bright chrome-ball pixels to measure the specular leak")
    out["specular_leak"] = max(0.0, float(np.median(r)))
    out["specular_leak_iqr"] = float(np.subtract(*np.percentile(r, [75, 25])))
    b = ball_pixels(cam, *diffuse)
    c, p = _ball_values(cross, b), _ball_values(parallel, b)
    bright = c > 0.1 * c.max() if c.size and c.max() > 0 else np.zeros(c.shape, bool)
    if bright.sum() < 20:
        raise CalibrationError(f"camera {cam.name}: too few lit pixels of the diffuse ball to measure the diffuse leak")
    d = (p[bright] - c[bright]) / (2 * c[bright])
    out["diffuse_leak"] = max(0.0, float(np.median(d)))
    out["diffuse_leak_iqr"] = float(np.subtract(*np.percentile(d, [75, 25])))
    return out
