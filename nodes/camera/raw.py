"""Raw sensor data: MIPI CSI-2 packed RAW10/RAW12 unpacking and Bayer binning (pure, vectorised, exact).

Packing (MIPI CSI-2, what a Luxonis OAK's raw output and many USB3 Vision
cameras send), per row of ``stride`` bytes:

* RAW10: 4 pixels in 5 bytes: ``p0[9:2] p1[9:2] p2[9:2] p3[9:2]``, then one
  byte holding ``p3[1:0] p2[1:0] p1[1:0] p0[1:0]`` (p0 in the low bits);
* RAW12: 2 pixels in 3 bytes: ``p0[11:4] p1[11:4]``, then
  ``p1[3:0] p0[3:0]`` (p0 in the low nibble).

Bayer binning turns a colour-filter mosaic into RGB at half the resolution
in each direction, without interpolation: each 2 x 2 cell gives
``[2 R, G1 + G2, 2 B]`` as uint16 (both greens summed, red and blue doubled
so the three channels share one scale), so the values stay exact integers,
linear in the light, with black level ``2 b`` and white level ``2 w``. A
cell with any clipped sample is set to the white level in all three
channels, so the saturation mask downstream sees it. Demosaicing would keep
the resolution but interpolates, mixing neighbouring pixels' light, which
the per-pixel ratios of the method do not need and are better without.
"""

from __future__ import annotations

import numpy as np

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")


class RawError(ValueError):
    """A raw buffer that does not hold the image it claims (the message says what is wrong)."""


def _rows(data, width: int, height: int, stride: int | None, bits: int) -> np.ndarray:
    per_group, group_px = {10: (5, 4), 12: (3, 2)}[bits]
    if width % group_px:
        raise RawError(f"RAW{bits} width {width} is not a multiple of {group_px}")
    row_bytes = width // group_px * per_group
    stride = row_bytes if stride is None else stride
    if stride < row_bytes:
        raise RawError(f"RAW{bits} stride {stride} is smaller than a row of {width} pixels ({row_bytes} bytes)")
    buf = np.frombuffer(data, np.uint8)
    if buf.size < stride * (height - 1) + row_bytes:
        raise RawError(f"RAW{bits} buffer of {buf.size} bytes is too small for {width} x {height} (stride {stride})")
    if buf.size >= stride * height:
        rows = buf[:stride * height].reshape(height, stride)
    else:  # the last row may end without its padding
        rows = np.lib.stride_tricks.as_strided(buf, (height, row_bytes), (stride, 1), writeable=False)
    return rows[:, :row_bytes].reshape(height, width // group_px, per_group)


def unpack_raw10(data, width: int, height: int, stride: int | None = None) -> np.ndarray:
    """MIPI RAW10 -> uint16 (height, width), values 0..1023."""
    g = _rows(data, width, height, stride, 10).astype(np.uint16)
    low = g[..., 4]
    out = np.empty((height, width // 4, 4), np.uint16)
    for i in range(4):
        out[..., i] = (g[..., i] << 2) | ((low >> (2 * i)) & 0x3)
    return out.reshape(height, width)


def unpack_raw12(data, width: int, height: int, stride: int | None = None) -> np.ndarray:
    """MIPI RAW12 -> uint16 (height, width), values 0..4095."""
    g = _rows(data, width, height, stride, 12).astype(np.uint16)
    out = np.empty((height, width // 2, 2), np.uint16)
    out[..., 0] = (g[..., 0] << 4) | (g[..., 2] & 0xF)
    out[..., 1] = (g[..., 1] << 4) | (g[..., 2] >> 4)
    return out.reshape(height, width)


def bayer_bin(mosaic: np.ndarray, pattern: str, white: int) -> np.ndarray:
    """2 x 2 Bayer binning: (h, w) mosaic -> (h/2, w/2, 3) uint16 ``[2R, G1+G2, 2B]`` (see the module docstring).

    ``white``: the mosaic's white level; cells with a sample at or above it become ``2 * white`` everywhere.
    """
    if pattern not in BAYER_PATTERNS:
        raise RawError(f"unknown Bayer pattern {pattern!r} (known: {', '.join(BAYER_PATTERNS)})")
    h, w = mosaic.shape
    if h % 2 or w % 2:
        raise RawError(f"a Bayer mosaic needs even sides, got {w} x {h}")
    if 2 * int(white) > 0xFFFF:
        raise RawError(f"white level {white} is too high to bin into 16 bits")
    cells = mosaic.reshape(h // 2, 2, w // 2, 2)
    pos = {pattern[0]: (0, 0), pattern[1]: (0, 1), pattern[2]: (1, 0), pattern[3]: (1, 1)}
    greens = [(0, 0), (0, 1), (1, 0), (1, 1)]
    greens = [p for p in greens if pattern[p[0] * 2 + p[1]] == "G"]
    sample = lambda rc: cells[:, rc[0], :, rc[1]].astype(np.uint16)  # noqa: E731
    out = np.empty((h // 2, w // 2, 3), np.uint16)
    out[..., 0] = sample(pos["R"]) * 2
    out[..., 1] = sample(greens[0]) + sample(greens[1])
    out[..., 2] = sample(pos["B"]) * 2
    clipped = (cells >= white).any(axis=(1, 3))
    out[clipped] = 2 * white
    return out
