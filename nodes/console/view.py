"""What the console shows, as pure functions of the messages: previews, histograms, the LED sphere, rates.

Every function takes arrays and returns JSON-ready values; nothing here touches a socket.
"""

from __future__ import annotations

import base64

import numpy as np

from lightstage.messages.colour import any_channel, channel_mean, srgb_encode
from lightstage.messages.types import VECTOR_MAPS

SATURATED = 0.98  # of the white level: shown red in the preview
HISTOGRAM_BINS = 64


def png_b64(rgb8: np.ndarray) -> str:
    import cv2
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb8[..., ::-1]))
    if not ok:
        raise ValueError("cannot encode a preview")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()


def downscale(image: np.ndarray, width: int) -> np.ndarray:
    """A strided view of ``image`` at most ``width`` pixels wide (no copy, no filtering: a live preview)."""
    step = max(1, int(np.ceil(image.shape[1] / width)))
    return image[::step, ::step]


def frame_preview(image: np.ndarray, black: float, white: float, width: int) -> dict:
    """A camera frame as the console shows it: an sRGB PNG of (value - black) / (white - black), pixels at
    or above ``SATURATED`` of the white level red; its histogram (``HISTOGRAM_BINS`` bins over [0, 1]) and
    the saturated fraction."""
    small = downscale(image, width).astype(np.float32)
    lin = (small - black) / max(white - black, 1e-12)
    sat = small >= black + SATURATED * (white - black)
    if sat.ndim == 3:
        sat = any_channel(sat)
    mono = channel_mean(lin) if lin.ndim == 3 else lin
    hist, _ = np.histogram(np.clip(mono, 0, 1), bins=HISTOGRAM_BINS, range=(0.0, 1.0))
    rgb = srgb_encode(lin if lin.ndim == 3 else np.repeat(lin[..., None], 3, axis=-1))
    rgb8 = np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    rgb8[sat] = (255, 0, 0)
    return {"png": png_b64(rgb8), "histogram": hist.tolist(), "saturated": float(sat.mean()),
            "width": int(image.shape[1]), "height": int(image.shape[0])}


def map_preview(name: str, arr: np.ndarray, width: int) -> str:
    """A map as a PNG: unit vectors (n + 1) / 2, colour sRGB at its 99.5th percentile, scalars over their
    1st-99th percentiles (NaN black)."""
    a = downscale(arr, width).astype(np.float32)
    if name in VECTOR_MAPS:
        v = (np.nan_to_num(a) + 1) / 2
    else:
        fin = a[np.isfinite(a)]
        if a.ndim == 3:
            white = float(np.percentile(fin[fin > 0], 99.5)) if (fin > 0).any() else 1.0
            v = srgb_encode(np.nan_to_num(a) / white)
        else:
            lo, hi = (np.percentile(fin, [1, 99]) if fin.size else (0.0, 1.0))
            v = (np.nan_to_num(a, nan=lo) - lo) / max(hi - lo, 1e-12)
            v = np.repeat(v[..., None], 3, axis=-1)
    return png_b64(np.rint(np.clip(v, 0, 1) * 255).astype(np.uint8))


def sphere_points(directions: np.ndarray) -> list[list[float]]:
    """LED directions as the console draws them: (x, y) on the view of the front (z > 0) or back
    hemisphere, and which (``[x, y, front]``, rounded)."""
    d = np.asarray(directions, dtype=np.float64)
    return [[round(float(x), 3), round(float(y), 3), int(z >= 0)] for x, y, z in d]


def rates(previous: dict | None, current: dict, period_s: float) -> dict:
    """Per topic, messages per second out and in and the drops, from two successive Stats ``topics``."""
    out = {}
    for topic, c in current.items():
        p = (previous or {}).get(topic, {})
        out[topic] = {k: round(max(0, c.get(k, 0) - p.get(k, 0)) / max(period_s, 1e-9), 2)
                      for k in ("out_msgs", "in_msgs")}
        out[topic]["drops"] = int(c.get("drops", 0))
    return out
