"""Merging a light state's photographs at several exposures into one linear image (pure, vectorised).

Each bracket i gives an estimate of the pixel's linear value (radiance, or
DN/s when uncalibrated)

    x_i = (z_i - b_i) / s_i,      s_i = t_i g_i k      (k: radiance_scale, 1 if uncalibrated)

from its DN ``z_i``, black level ``b_i``, exposure ``t_i`` and gain ``g_i``.
For a linear sensor the variance of z_i is the shot noise plus the read and
quantisation noise, ``var z_i = (z_i - b_i) / e_i + r^2 + q^2`` (``e_i``:
electrons per DN at that gain), so

    var x_i = (x s_i / e_i + r^2 + q^2) / s_i^2 .

The minimum-variance unbiased combination weighs each unclipped bracket by
``w_i = 1 / var x_i``: ``x = sum w_i x_i / sum w_i`` (Granados, Ajdin, Wand,
Theobalt, Seidel, Lensch, "Optimal HDR reconstruction with linear digital
cameras", CVPR 2010). The variances are evaluated at a first estimate of x
(the longest unclipped bracket's), not at each bracket's own noisy z_i,
which would bias the weights towards darker draws. Brackets at or above
their white level get weight 0; a pixel clipped in every bracket keeps the
shortest one's value and is marked saturated. Without a noise model the
weights fall back to ``s_i^2`` (the same, read-noise limited).

The effective DN per unit of the merge, ``sum over unclipped i of s_i``, is
what a single exposure with the same shot noise would have: it goes to the
SeparatedFrame (``exposure_scale``) for noise-aware confidence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightstage.messages.colour import any_channel


class MergeError(ValueError):
    """Brackets that cannot be merged (the message names them)."""


@dataclass
class Merged:
    image: np.ndarray  # float32 (h, w[, c]): linear value per unit of s (radiance or DN/s)
    saturated: np.ndarray  # bool (h, w): clipped in every bracket
    scale: np.ndarray  # float32 (h, w): effective DN per unit (sum of s_i over unclipped brackets)


def bracket_scale(frame) -> float:
    """s_i of a frame: DN per unit of the linear value."""
    return frame.exposure_s * frame.gain * (frame.radiance_scale if frame.radiance_scale > 0 else 1.0)


def merge_brackets(frames, *, tile_px: int = 1 << 15) -> Merged:
    """Merge the frames of one light state (Frame messages, any order) into one linear image.

    Works in tiles of about ``tile_px`` pixels, in place, so the temporaries stay in cache.
    """
    frames = sorted(frames, key=bracket_scale)  # shortest first
    shape = frames[0].image.shape
    for f in frames:
        if f.image.shape != shape:
            raise MergeError(f"{f.camera}/{f.pattern}/{f.polarization}: bracket {f.bracket} is {f.image.shape}, "
                             f"bracket {frames[0].bracket} is {shape}")
    f32 = np.float32
    h, w = shape[:2]
    image = np.empty(shape, f32)
    saturated = np.empty((h, w), bool)
    scale = np.empty((h, w), f32)
    params = []
    for f in frames:
        s = bracket_scale(f)
        e = f.noise.get("e_per_dn", 0.0)
        floor = f.noise.get("read_noise_dn", 0.0) ** 2 + (1.0 / 12.0 if f.image.dtype.kind == "u" else 0.0)
        # var x_i = a_i x + b_i (see the module docstring); without a model, weights s_i^2 (a = 0, b = 1 / s^2)
        a, b = (s / e / (s * s) if e > 0 else 0.0, floor / (s * s)) if (e > 0 or floor > 0) else (0.0, 1.0 / (s * s))
        params.append((f, f32(1.0 / s), f32(f.black_level), f.white_level, f32(s), f32(a), f32(b)))
    rows = max(1, tile_px // w)
    for r0 in range(0, h, rows):
        sl = slice(r0, min(h, r0 + rows))
        _merge_tile(params, sl, image[sl], saturated[sl], scale[sl])
    return Merged(image, saturated, scale)


def _merge_tile(params, sl, out, saturated, scale) -> None:
    f32 = np.float32
    values, clipped = [], []
    for f, inv_s, black, white, _, _, _ in params:
        z = f.image[sl]
        c = z >= white
        clipped.append(c if c.ndim == 2 else any_channel(c))
        v = z.astype(f32)
        v -= black
        v *= inv_s
        values.append(v)
    # first estimate: the longest bracket not clipped at the pixel (the shortest where all are)
    out[...] = values[0]
    for v, c in zip(values[1:], clipped[1:]):
        np.copyto(out, v, where=~c[..., None] if v.ndim == 3 else ~c)
    lum = np.maximum(out, f32(0))
    num = np.zeros_like(out)
    den = np.zeros_like(out)
    scale[...] = 0
    w = np.empty_like(out)
    for (f, _, _, _, s, a, b), v, c in zip(params, values, clipped):
        np.multiply(lum, a, out=w)
        w += b
        np.reciprocal(w, out=w)  # w_i = 1 / var x_i
        keep = ~c
        w *= keep[..., None] if w.ndim == 3 else keep
        den += w
        w *= v
        num += w
        scale += keep * s
    np.logical_and.reduce(clipped, out=saturated)
    np.divide(num, den, out=out, where=den > 0)  # all clipped: the shortest's (clipped) value stays
