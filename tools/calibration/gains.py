"""LED gains per colour channel, and dead LEDs, from a white diffuse ball photographed one light at a time.

With LED k alone lit, a Lambertian ball of albedo rho shows, per pixel and
channel c (cross polarization: the diffuse alone)

    I_pc = g_kc rho_c / pi * max(n_p . l_k(X_p), 0) * |P_k - s|^2 / |P_k - X_p|^2

(l_k(X): unit vector from the surface point to the LED at P_k; the falloff
refers the output to the subject centre s, where the patterns are defined).
Given the LED positions (the lights calibration), the shading s_kp is known
and g_kc rho_c = sum_p I_pc s_kp / sum_p s_kp^2 (least squares over the
ball's lit pixels). Gains are then divided by their mean over the working
LEDs, per channel: rho_c cancels and what is left is each LED's output and
colour relative to the average LED.

An LED whose lit side the cameras cannot see (less than :data:`MIN_LIT_FRACTION`
of the ball's visible pixels lit) is not measured. One giving less than
:data:`DEAD_FRACTION` of the median is dead; less than :data:`WEAK_FRACTION`,
failing (reported, still used).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fixture import CameraGeometry, ball_pixels

MIN_LIT_FRACTION = 0.15
DEAD_FRACTION = 0.05
WEAK_FRACTION = 0.6
MAX_VIEW_DEG = 70.0  # pixels nearer the limb than this are left out (their normals are the least certain)


@dataclass
class GainsResult:
    channel_gains: np.ndarray  # (n, c), mean 1 per channel over working measured LEDs
    measured: np.ndarray  # (n,) bool
    dead: np.ndarray  # (n,) bool
    weak: np.ndarray  # (n,) bool
    fit_residual: np.ndarray  # (n,) relative RMS residual of the shading fit
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        m = self.measured & ~self.dead
        g = self.channel_gains[m].mean(axis=1) if m.any() else np.array([])
        return {"measured": int(self.measured.sum()), "dead": np.flatnonzero(self.dead).tolist(),
                "weak": np.flatnonzero(self.weak).tolist(),
                "unmeasured": np.flatnonzero(~self.measured).tolist(),
                "gain_range": [round(float(g.min()), 4), round(float(g.max()), 4)] if g.size else None,
                "median_fit_residual": round(float(np.nanmedian(self.fit_residual[m])), 5) if m.any() else None,
                "notes": self.notes}


def shading(ball, position: np.ndarray, subject_center) -> np.ndarray:
    """s_kp of the module docstring for one LED position, per pixel of ``ball``."""
    vec = position - ball.X
    d2 = np.sum(vec * vec, axis=1)
    l_dir = vec / np.sqrt(d2)[:, None]
    ref = np.sum((position - np.asarray(subject_center, dtype=np.float64)) ** 2)
    return np.maximum(np.sum(ball.n * l_dir, axis=1), 0.0) / np.pi * ref / d2


def solve_gains(images: dict[str, dict[int, np.ndarray]], cams: dict[str, CameraGeometry], ball: tuple,
                positions: np.ndarray, *, subject_center) -> GainsResult:
    """Per-LED, per-channel gains (module docstring). ``images``: camera -> LED -> linear photograph
    (h, w) or (h, w, c) with that LED alone lit, cross polarization; ``ball``: (world centre, radius)."""
    n = len(positions)
    center, radius = ball
    pix = {c: ball_pixels(cams[c], center, radius) for c in images}
    channels = next(iter(next(iter(images.values())).values()))
    channels = channels.shape[2] if channels.ndim == 3 else 1
    raw = np.full((n, channels), np.nan)
    resid = np.full(n, np.nan)
    for k in range(n):
        # (shading, pixel values) of every camera that photographed LED k, away from the ball's limb
        samples = []
        for c, per_led in images.items():
            if k in per_led:
                b = pix[c]
                use = b.cos_view > np.cos(np.radians(MAX_VIEW_DEG))
                samples.append((shading(b, positions[k], subject_center)[use],
                                per_led[k].reshape(-1, channels)[b.index[use]].astype(np.float64)))
        if not samples:
            continue
        s = np.concatenate([a for a, _ in samples])
        img = np.concatenate([v for _, v in samples])
        den = float(s @ s)
        if den <= 0 or np.sum(s > 0) < MIN_LIT_FRACTION * max(len(s), 1):
            continue
        raw[k] = (s @ img) / den
        rss = float(np.sum((img - s[:, None] * raw[k][None, :]) ** 2))
        resid[k] = np.sqrt(rss / max(float(np.sum(img * img)), 1e-300))
    measured = np.all(np.isfinite(raw), axis=1)
    mono = np.full(n, np.nan)
    mono[measured] = raw[measured].mean(axis=1)
    level = np.nanmedian(mono[measured]) if measured.any() else 0.0
    dead = measured & (mono < DEAD_FRACTION * level)
    weak = measured & ~dead & (mono < WEAK_FRACTION * level)
    ok = measured & ~dead
    gains = np.ones((n, channels))
    if ok.any():
        gains[ok] = raw[ok] / raw[ok].mean(axis=0, keepdims=True)
    notes = [f"LED {k} gives {mono[k] / level:.0%} of the median LED: failing?" for k in np.flatnonzero(weak)]
    return GainsResult(gains, measured, dead, weak, resid, notes)
