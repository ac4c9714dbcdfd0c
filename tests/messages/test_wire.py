import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import given, settings, strategies as st

from lightstage.messages import types as T
from lightstage.messages.wire import DecodeError, EncodeError, decode, encode, registered_schemas
from tests.messages.corrupt import MUTATIONS, corrupted, valid_frames


def sample_messages():
    img = np.arange(24, dtype=np.uint16).reshape(4, 6)
    f32 = np.linspace(-1, 1, 24, dtype=np.float32).reshape(4, 6)
    cam = dict(intrinsics=[100.0, 0, 3, 0, 100.0, 2, 0, 0, 1], pose=[float(i == j) for i in range(4) for j in range(4)],
               noise={"e_per_dn": 2.0, "read_noise_dn": 1.5})
    return [
        T.SessionStart(pattern_set="isotropic", patterns=["full", "x"], polarizations=["cross", "parallel"],
                       cameras=["cam0"], layout={"kind": "even", "n": 156}, layout_hash="abc", bit_depth=16,
                       settle_s=0.01, calibration={"leak": 0.01}, scene={"name": "orange"}, session="s1"),
        T.SessionEnd(status="complete", reason="", steps_total=14, steps_done=14, frames_expected=14,
                     frames_received=14, retries=0, session="s1"),
        T.LightState(step=3, steps_total=14, pattern="q0", polarization="cross", bit_depth=16, attempt=0,
                     levels=np.arange(156, dtype=np.uint16), session="s1", capture_ns=123),
        T.Frame(camera="cam0", pattern="full", polarization="cross", step=0, exposure_s=0.01, gain=1.0,
                black_level=64.0, white_level=65535.0, bit_depth=16, backend="sim", image=img, radiance_scale=0.0, **cam),
        T.Frame(camera="cam0", pattern="full", polarization="cross", step=0, exposure_s=0.01, gain=1.0,
                black_level=0.0, white_level=255.0, bit_depth=8, backend="sim", radiance_scale=0.0,
                image=np.zeros((4, 6, 3), np.uint8), **cam),
        T.FrameNotice(camera="cam0", step=1, pattern="x", polarization="cross", status="ok", detail="", frame_seq=1),
        T.SeparatedFrame(camera="cam0", pattern="x", exposure_s=0.01, units="radiance", specular=f32, diffuse=f32 * 2,
                         saturated=np.zeros((4, 6), np.uint8), **cam),
        T.Maps(camera="cam0", complete=False, missing=["q2"], omitted=["sigma"], labels={"albedo": "linear"},
               layout_hash="abc", lut_version="1", output_dir="/out",
               maps={"specular_albedo": f32, "specular_normal": np.zeros((4, 6, 3), np.float32),
                     "valid": np.ones((4, 6), np.uint8)}),
        T.Log(level="info", event="x.y", text="hello", fields={"a": 1}),
        T.Stats(uptime_s=1.0, period_s=1.0, topics={"t": {"in_msgs": 1}}, extra={}),
    ]


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: type(m).__name__)
def test_roundtrip(msg):
    frames = encode("t/x", msg, seq=5, source="node", pub_id=9)
    out, meta = decode(frames)
    assert type(out) is type(msg)
    assert (meta.topic, meta.seq, meta.source, meta.pub_id, meta.schema) == ("t/x", 5, "node", 9, msg.SCHEMA)
    for name, value in vars(msg).items():
        got = getattr(out, name)
        if isinstance(value, np.ndarray):
            assert got.dtype == value.dtype and np.array_equal(got, value)
            assert not got.flags.writeable
        elif isinstance(value, dict) and value and isinstance(next(iter(value.values())), np.ndarray):
            assert set(got) == set(value)
            for k in value:
                assert np.array_equal(got[k], value[k])
        else:
            assert got == value


def test_every_type_registered():
    assert set(registered_schemas()) == set(T.MESSAGE_TYPES)


def test_zero_copy_over_real_sockets():
    """Arrays decoded from a copy=False receive are views of the zmq frame, not copies."""
    ctx = zmq.Context()
    a, b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    a.bind("inproc://zc")
    b.connect("inproc://zc")
    img = np.arange(1 << 20, dtype=np.uint16).reshape(1024, 1024)
    msg = sample_messages()[3]
    msg.image = img
    a.send_multipart(encode("cam0/frames", msg, seq=0, source="a", pub_id=1), copy=False)
    frames = b.recv_multipart(copy=False)
    out, _ = decode(frames)
    assert np.shares_memory(out.image, np.frombuffer(frames[2].buffer, np.uint8))
    assert np.array_equal(out.image, img)
    a.close(); b.close(); ctx.term()


def test_encode_sends_caller_buffers_without_copy():
    msg = sample_messages()[3]
    frames = encode("t", msg, seq=0, source="a", pub_id=1)
    assert frames[2] is msg.image


def test_encode_rejects_bad_messages():
    msg = sample_messages()[3]
    msg.image = np.zeros((4, 6), np.int32)
    with pytest.raises(EncodeError, match="image: dtype <i4 not allowed"):
        encode("t", msg, seq=0, source="a", pub_id=1)
    msg = sample_messages()[3]
    msg.step = "three"
    with pytest.raises(EncodeError, match="step: expected int"):
        encode("t", msg, seq=0, source="a", pub_id=1)


def test_big_endian_and_strided_arrays_are_normalised():
    msg = sample_messages()[3]
    base = np.arange(48, dtype=">u2").reshape(4, 12)
    msg.image = base[:, ::2]
    out, _ = decode(encode("t", msg, seq=0, source="a", pub_id=1))
    assert out.image.dtype == np.dtype("<u2") and np.array_equal(out.image, base[:, ::2])


@pytest.mark.parametrize("mutation, field", [
    ("m_drop_buffer", "buffers"),
    ("m_unknown_schema", "schema"),
    ("m_bad_version", "version"),
    ("m_extra_body_field", "body.surprise"),
    ("m_shape_mismatch", "buffers[0].shape"),
    ("m_truncate_buffer", "buffers[0].shape"),
    ("m_buffer_field", "buffers[0].field"),
    ("m_only_topic", "frames"),
    ("m_negative_seq", "seq"),
])
def test_decode_error_names_the_field(mutation, field):
    rng = np.random.default_rng(0)
    mut = dict((m.__name__, m) for m in MUTATIONS)[mutation]
    with pytest.raises(DecodeError) as info:
        decode(mut(valid_frames(), rng))
    assert info.value.field == field, str(info.value)


def test_decode_error_missing_and_mistyped_body_field():
    h = msgpack.unpackb(valid_frames()[1])
    del h["body"]["exposure_s"]
    with pytest.raises(DecodeError, match=r"body.exposure_s: missing field"):
        decode([b"frames", msgpack.packb(h), valid_frames()[2]])
    h = msgpack.unpackb(valid_frames()[1])
    h["body"]["intrinsics"] = [1.0, "two"]
    with pytest.raises(DecodeError, match=r"body.intrinsics\[1\]: expected float, got str"):
        decode([b"frames", msgpack.packb(h), valid_frames()[2]])


@settings(max_examples=10_000, deadline=None, derandomize=True)
@given(st.sampled_from(MUTATIONS), st.integers(0, 2**32 - 1))
def test_fuzz_mutated_messages_raise_decode_error_only(mutation, seed):
    frames = corrupted(np.random.default_rng(seed), mutation=mutation)
    with pytest.raises(DecodeError):
        decode(frames)


@settings(max_examples=2_000, deadline=None, derandomize=True)
@given(st.lists(st.binary(max_size=64), min_size=0, max_size=5))
def test_fuzz_random_frames_raise_decode_error_only(frames):
    with pytest.raises(DecodeError):
        decode(frames)


def test_a_type_error_deep_in_a_field_names_its_place():
    """The checks are worked out once per type; an error still says which item or entry broke it."""
    from typing import Any, Optional
    from lightstage.messages.wire import DecodeError, check_value
    check_value([1.0, 2, 3.5], list[float], "body.pose")
    check_value({"a": [1, 2], "b": []}, dict[str, list[int]], "body.m")
    check_value(None, Optional[list[int]], "body.o")
    check_value({"x": object()}, dict[str, Any], "body.any")
    cases = [([1.0, "2", 3.0], list[float], "body.pose", "body.pose[1]", "expected float, got str"),
             ([1, True], list[int], "body.steps", "body.steps[1]", "expected int, got bool"),
             ({"a": [1, 2], "b": [3, 2.5]}, dict[str, list[int]], "body.m", "body.m.b[1]", "expected int, got float"),
             ({1: 2}, dict[str, int], "body.m", "body.m", "map keys must be str"),
             ("x", Optional[list[int]], "body.o", "body.o", "got str"),
             ((1, 2), list[int], "body.t", "body.t", "expected list, got tuple")]
    for value, tp, place, field, text in cases:
        with pytest.raises(DecodeError) as info:
            check_value(value, tp, place)
        assert info.value.field == field and text in info.value.reason, (field, info.value.field, info.value.reason)
