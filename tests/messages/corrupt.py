"""Ways to break a valid message, each guaranteed to make it undecodable.

Shared by the in-process fuzz test (hypothesis) and the real-process test
that feeds a node garbage and checks every message is counted.
"""

from __future__ import annotations

import msgpack
import numpy as np

from lightstage.messages.types import Frame
from lightstage.messages.wire import encode


def valid_frames(seq: int = 0, shape=(4, 6), dtype="<u2") -> list[bytes]:
    img = (np.arange(int(np.prod(shape))) % 200).astype(dtype).reshape(shape)
    msg = Frame(camera="cam0", pattern="full", polarization="cross", step=seq, exposure_s=0.01, gain=1.0,
                black_level=0.0, white_level=65535.0, bit_depth=16, intrinsics=[1.0] * 9, pose=[0.0] * 16,
                noise={"e_per_dn": 1.0, "read_noise_dn": 1.0}, radiance_scale=0.0, backend="test", image=img, session="s")
    return [bytes(memoryview(f)) if not isinstance(f, bytes) else f
            for f in encode("frames", msg, seq=seq, source="fuzz", pub_id=7)]


def _header(frames):
    return msgpack.unpackb(frames[1], raw=False)


def _with_header(frames, header):
    return [frames[0], msgpack.packb(header, use_bin_type=True), *frames[2:]]


def m_drop_header_key(frames, rng):
    h = _header(frames)
    del h[rng.choice(sorted(h))]
    return _with_header(frames, h)


def m_extra_header_key(frames, rng):
    h = _header(frames)
    h["unexpected_" + str(rng.integers(1000))] = 1
    return _with_header(frames, h)


_WRONG = {"schema": 5, "version": "1", "seq": "0", "capture_ns": 1.5, "publish_ns": None, "source": 3,
          "pub_id": "x", "session": [], "body": [], "buffers": {}}


def m_header_type(frames, rng):
    h = _header(frames)
    key = rng.choice(sorted(_WRONG))
    h[key] = _WRONG[key]
    return _with_header(frames, h)


def m_unknown_schema(frames, rng):
    h = _header(frames)
    h["schema"] = "NoSuchSchema" + str(rng.integers(100))
    return _with_header(frames, h)


def m_bad_version(frames, rng):
    from lightstage.messages.wire import registered_schemas
    h = _header(frames)
    h["version"] = max(registered_schemas()[h["schema"]]) + int(rng.integers(1, 1000))  # one no decoder knows
    return _with_header(frames, h)


def m_drop_body_field(frames, rng):
    h = _header(frames)
    del h["body"][rng.choice(sorted(h["body"]))]
    return _with_header(frames, h)


def m_extra_body_field(frames, rng):
    h = _header(frames)
    h["body"]["surprise"] = 1
    return _with_header(frames, h)


def m_body_type(frames, rng):
    h = _header(frames)
    key = rng.choice(sorted(h["body"]))
    v = h["body"][key]
    h["body"][key] = 3 if isinstance(v, (str, list, dict)) else "not-a-number"
    return _with_header(frames, h)


def m_negative_seq(frames, rng):
    h = _header(frames)
    h["seq"] = -int(rng.integers(1, 100))
    return _with_header(frames, h)


def m_truncate_buffer(frames, rng):
    cut = int(rng.integers(1, len(frames[2])))
    return [*frames[:2], frames[2][:-cut]]


def m_extend_buffer(frames, rng):
    return [*frames[:2], frames[2] + bytes(int(rng.integers(1, 9)))]


def m_shape_mismatch(frames, rng):
    h = _header(frames)
    h["buffers"][0]["shape"] = [s + int(rng.integers(1, 4)) for s in h["buffers"][0]["shape"]]
    return _with_header(frames, h)


def m_bad_dtype(frames, rng):
    h = _header(frames)
    h["buffers"][0]["dtype"] = rng.choice([">u2", "<c8", "O", "float", "<i2", "<f8"])
    return _with_header(frames, h)


def m_drop_buffer(frames, rng):
    return frames[:2]


def m_extra_buffer(frames, rng):
    return [*frames, bytes(int(rng.integers(0, 16)))]


def m_buffer_field(frames, rng):
    h = _header(frames)
    h["buffers"][0]["field"] = rng.choice(["camera", "nope", "specular"])
    return _with_header(frames, h)


def m_garbage_header(frames, rng):
    n = int(rng.integers(0, 64))
    raw = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    return [frames[0], raw, *frames[2:]]


def m_truncated_header(frames, rng):
    return [frames[0], frames[1][: int(rng.integers(0, len(frames[1])))], *frames[2:]]


def m_non_map_header(frames, rng):
    options = [[1, 2], 3, "header", None]
    return [frames[0], msgpack.packb(options[int(rng.integers(len(options)))]), *frames[2:]]


def m_only_topic(frames, rng):
    return frames[:1]


MUTATIONS = [m_drop_header_key, m_extra_header_key, m_header_type, m_unknown_schema, m_bad_version,
             m_drop_body_field, m_extra_body_field, m_body_type, m_negative_seq, m_truncate_buffer,
             m_extend_buffer, m_shape_mismatch, m_bad_dtype, m_drop_buffer, m_extra_buffer, m_buffer_field,
             m_garbage_header, m_truncated_header, m_non_map_header, m_only_topic]


def corrupted(rng: np.random.Generator, seq: int = 0, mutation=None) -> list[bytes]:
    """One undecodable message: one mutation of a valid one (two could cancel out)."""
    mut = mutation or MUTATIONS[int(rng.integers(len(MUTATIONS)))]
    return mut(valid_frames(seq), rng)
