"""The separator's compiled pass (nodes/separator/fused.py) against the numpy passes it replaces: equal to the bit."""

import numpy as np
import pytest

from lightstage.messages.types import Frame
from lightstage.nodes.separator import fused
from lightstage.nodes.separator.separate import separate


@pytest.fixture(scope="module", autouse=True)
def kernel_ready():
    fused.load()
    assert fused.ready()


def frame(pol, img, *, white=1000.0, black=10.0, gain=1.0):
    return Frame(camera="cam0", pattern="x", polarization=pol, step=0, exposure_s=0.01, gain=gain, black_level=black,
                 white_level=white, bit_depth=16, intrinsics=[], pose=[], noise={}, radiance_scale=0.0, backend="test",
                 image=img, session="s1")


def pair_of(dtype, channels, rng, white):
    shape = (23, 17) if channels == 1 else (23, 17, channels)
    if np.dtype(dtype).kind == "u":
        top = int(min(np.iinfo(dtype).max, white + 2))
        c, p = rng.integers(0, top, shape).astype(dtype), rng.integers(0, top, shape).astype(dtype)
        c.flat[7], p.flat[2 * channels] = np.ceil(white), np.floor(white)  # one at white, one just below it
    else:
        c, p = rng.uniform(-0.1, white * 1.01, shape).astype(dtype), rng.uniform(-0.1, white * 1.01, shape).astype(dtype)
        c.flat[5], p.flat[9], c.flat[11] = np.nan, np.inf, -np.inf
        c.flat[13] = np.float32(white)  # clipped only where compared as numpy compares float32 with a float
    return c, p


@pytest.mark.parametrize("dtype, white", [(np.uint8, 250.0), (np.uint16, 999.5), (np.uint16, 65535.0),
                                          (np.float32, 0.7)])
@pytest.mark.parametrize("channels", [1, 3, 4])
@pytest.mark.parametrize("leaks", [(0.0, 0.0), (0.03, 0.02)])
def test_the_compiled_pass_equals_the_numpy_passes_to_the_bit(dtype, white, channels, leaks):
    rng = np.random.default_rng(channels)
    c, p = pair_of(dtype, channels, rng, white)
    black = 10.0 if np.dtype(dtype).kind == "u" else 0.01
    cross, parallel = frame("cross", c, white=white, black=black), frame("parallel", p, white=white, black=black)
    assert fused.pair(c, p, white, white, black, np.float32(100.0)) is not None  # the kernel applies here
    got = separate(cross, parallel, specular_leak=leaks[0], diffuse_leak=leaks[1])
    want = separate(cross, parallel, specular_leak=leaks[0], diffuse_leak=leaks[1], kernel="numpy")
    for name in ("specular", "diffuse", "saturated"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), name  # the bits, NaN included
    assert 0 < want.saturated.sum() < want.saturated.size
    if dtype == np.float32:
        assert got.saturated.flat[13 // channels] == 1  # float32(0.7) >= 0.7 as float32, not as float64


def test_frames_the_kernel_does_not_take_go_to_numpy():
    img = np.zeros((8, 6, 3), np.uint16)
    inv = np.float32(1.0)
    assert fused.pair(img, img, 1.0, 1.0, 0.0, inv) is not None
    assert fused.pair(img, img.astype(np.uint8), 1.0, 1.0, 0.0, inv) is None  # dtypes differ
    assert fused.pair(img.astype(np.int32), img.astype(np.int32), 1.0, 1.0, 0.0, inv) is None  # not compiled for
    assert fused.pair(img[:, ::2], img[:, ::2], 1.0, 1.0, 0.0, inv) is None  # strided view
    strided = np.arange(8 * 12 * 3, dtype=np.uint16).reshape(8, 12, 3)[:, ::2]
    c, p = frame("cross", strided), frame("parallel", strided + np.uint16(3))
    got, want = separate(c, p), separate(c, p, kernel="numpy")  # still separated, by numpy
    assert np.array_equal(got.specular, want.specular) and np.array_equal(got.saturated, want.saturated)
    with pytest.raises(ValueError, match="kernel must be 'fused' or 'numpy'"):
        separate(c, p, kernel="numba")


def test_before_the_kernel_is_ready_numpy_separates(monkeypatch):
    monkeypatch.setattr(fused, "_kernel", None)
    img = np.ones((4, 4), np.uint16)
    assert not fused.ready() and fused.pair(img, img, 1.0, 1.0, 0.0, np.float32(1.0)) is None
    sep = separate(frame("cross", img), frame("parallel", img * np.uint16(3)))
    assert np.array_equal(sep.specular, np.full((4, 4), 200.0, np.float32))


def test_frames_as_they_come_off_the_wire_take_the_compiled_pass():
    """A received Frame's image is a read-only view of the message's buffer: the kernel takes it as it is."""
    from lightstage.messages.wire import decode, encode

    rng = np.random.default_rng(5)
    c, p = rng.integers(0, 1001, (20, 30, 3)).astype(np.uint16), rng.integers(0, 1001, (20, 30, 3)).astype(np.uint16)
    received = []
    for f in (frame("cross", c), frame("parallel", p)):
        parts = encode("cam0/frames", f, seq=1, source="cam0", pub_id=1)
        msg, _ = decode([bytes(x) if not isinstance(x, bytes) else x for x in parts])
        assert not msg.image.flags.writeable
        received.append(msg)
    assert fused.pair(received[0].image, received[1].image, 1000.0, 1000.0, 10.0, np.float32(100.0)) is not None
    got, want = separate(*received), separate(frame("cross", c), frame("parallel", p), kernel="numpy")
    for name in ("specular", "diffuse", "saturated"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
