"""Colour encodings shared by map files, previews and viewers, and the one way an image's channels are reduced.

``srgb_encode``: the sRGB transfer function (IEC 61966-2-1): 12.92 x below 0.0031308, else
1.055 x^(1/2.4) - 0.055, on values clipped to [0, 1]. ``REC709``: the chromaticities of linear Rec.709 /
sRGB primaries with a D65 white, as the EXR ``chromaticities`` attribute orders them.

``channel_mean``, ``any_channel``, ``all_channels``: an (h, w, c) image's channels reduced to one (h, w)
plane, with the results of ``np.mean``, ``np.any`` and ``np.all`` over the last axis. numpy reduces a short
last axis element by element: on a 4 MP RGB image its ``mean(axis=-1)`` takes ~90 ms and ``any(axis=-1)``
~80 ms, the same sums over the channels' strided views ~8 ms (measured on this project's 2-core machines).
"""

from __future__ import annotations

import numpy as np

#: (red x, y, green x, y, blue x, y, white x, y)
REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (values outside [0, 1] are clipped first)."""
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def channel_mean(image: np.ndarray) -> np.ndarray:
    """``image.mean(axis=-1)`` of an (h, w, c) image, summed channel by channel (see the module docstring).

    The same dtype and values as numpy's: integers are averaged in float64, float16 in float32 (returned as
    float16), other floats in their own dtype, the channels added in order.
    """
    c = image.shape[-1]
    if image.dtype.kind in "biu":
        acc = np.dtype(np.float64)
    else:
        acc = np.dtype(np.float32) if image.dtype == np.float16 else image.dtype
    out = image[..., 0].astype(acc)
    for k in range(1, c):
        out += image[..., k]
    out /= acc.type(c)
    return out if image.dtype.kind in "biu" or acc == image.dtype else out.astype(image.dtype)


def any_channel(mask: np.ndarray) -> np.ndarray:
    """``mask.any(axis=-1)`` of an (h, w, c) boolean array, channel by channel (see the module docstring)."""
    out = mask[..., 0].astype(bool)
    for k in range(1, mask.shape[-1]):
        out |= mask[..., k]
    return out


def all_channels(mask: np.ndarray) -> np.ndarray:
    """``mask.all(axis=-1)`` of an (h, w, c) boolean array, channel by channel (see the module docstring)."""
    out = mask[..., 0].astype(bool)
    for k in range(1, mask.shape[-1]):
        out &= mask[..., k]
    return out
