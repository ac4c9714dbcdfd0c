"""Colour encodings shared by map files, previews and viewers.

``srgb_encode``: the sRGB transfer function (IEC 61966-2-1): 12.92 x below 0.0031308, else
1.055 x^(1/2.4) - 0.055, on values clipped to [0, 1]. ``REC709``: the chromaticities of linear Rec.709 /
sRGB primaries with a D65 white, as the EXR ``chromaticities`` attribute orders them.
"""

from __future__ import annotations

import numpy as np

#: (red x, y, green x, y, blue x, y, white x, y)
REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (values outside [0, 1] are clipped first)."""
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
