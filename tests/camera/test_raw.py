"""Raw sensor data: RAW10/RAW12 unpacking and Bayer binning, bit-exact against packers written from the spec."""

import numpy as np
import pytest

from lightstage.nodes.camera.raw import RawError, bayer_bin, unpack_raw10, unpack_raw12


def pack_raw10(px: np.ndarray, stride: int | None = None) -> bytes:
    """MIPI RAW10, written bit by bit from the spec (independent of the unpacker's arithmetic)."""
    h, w = px.shape
    rows = []
    for row in px:
        out = bytearray()
        for g in range(0, w, 4):
            four = [int(v) for v in row[g:g + 4]]
            out += bytes(v >> 2 for v in four)
            out.append(sum((v & 3) << (2 * i) for i, v in enumerate(four)))
        if stride:
            out += bytes(stride - len(out))
        rows.append(bytes(out))
    return b"".join(rows)


def pack_raw12(px: np.ndarray, stride: int | None = None) -> bytes:
    h, w = px.shape
    rows = []
    for row in px:
        out = bytearray()
        for g in range(0, w, 2):
            a, b = int(row[g]), int(row[g + 1])
            out += bytes([a >> 4, b >> 4, ((b & 0xF) << 4) | (a & 0xF)])
        if stride:
            out += bytes(stride - len(out))
        rows.append(bytes(out))
    return b"".join(rows)


@pytest.mark.parametrize("stride", [None, 96])
def test_raw10_unpacks_every_value_exactly(stride):
    rng = np.random.default_rng(0)
    px = rng.integers(0, 1024, (6, 32), dtype=np.uint16)
    px[0, :4] = [0, 1023, 512, 3]  # extremes and the low bits of each position
    assert np.array_equal(unpack_raw10(pack_raw10(px, stride), 32, 6, stride), px)


@pytest.mark.parametrize("stride", [None, 64])
def test_raw12_unpacks_every_value_exactly(stride):
    rng = np.random.default_rng(1)
    px = rng.integers(0, 4096, (5, 40), dtype=np.uint16)
    px[0, :2] = [4095, 15]
    assert np.array_equal(unpack_raw12(pack_raw12(px, stride), 40, 5, stride), px)


def test_raw_buffers_that_do_not_fit_are_refused():
    px = np.zeros((4, 8), np.uint16)
    with pytest.raises(RawError, match="too small"):
        unpack_raw10(pack_raw10(px)[:-1], 8, 4)
    with pytest.raises(RawError, match="not a multiple of 4"):
        unpack_raw10(b"\0" * 100, 6, 4)
    with pytest.raises(RawError, match="stride 5 is smaller than a row"):
        unpack_raw12(b"\0" * 100, 8, 4, stride=5)


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_bayer_binning_is_exact_and_linear(pattern):
    rng = np.random.default_rng(2)
    h, w = 6, 8
    r, g1, g2, b = (rng.integers(60, 1000, (h // 2, w // 2)) for _ in range(4))
    mosaic = np.zeros((h, w), np.uint16)
    where = {"RGGB": ("R", "G", "G", "B"), "BGGR": ("B", "G", "G", "R"), "GRBG": ("G", "R", "B", "G"),
             "GBRG": ("G", "B", "R", "G")}[pattern]
    greens = iter((g1, g2))
    for (dy, dx), ch in zip(((0, 0), (0, 1), (1, 0), (1, 1)), where):
        mosaic[dy::2, dx::2] = {"R": r, "B": b}.get(ch) if ch != "G" else next(greens)
    out = bayer_bin(mosaic, pattern, white=1023)
    assert out.dtype == np.uint16 and out.shape == (3, 4, 3)
    assert np.array_equal(out[..., 0], 2 * r) and np.array_equal(out[..., 1], g1 + g2)
    assert np.array_equal(out[..., 2], 2 * b)
    # linear: twice the light, twice the values
    assert np.array_equal(bayer_bin(mosaic // 2 * 2, pattern, 1023), 2 * bayer_bin(mosaic // 2, pattern, 1023))


def test_a_clipped_sample_saturates_its_whole_cell():
    mosaic = np.full((4, 4), 100, np.uint16)
    mosaic[1, 0] = 1023  # one green of the top-left cell clipped: G1 + G2 alone would not show it
    out = bayer_bin(mosaic, "RGGB", white=1023)
    assert (out[0, 0] == 2046).all() and (out[1, 1] == [200, 200, 200]).all()
