"""The serial protocol and the DMX framing, byte for byte (pure functions)."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lightstage.nodes.light_controller import dmx, protocol as P


def test_crc_check_value():
    assert P.crc16_ccitt(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=1200))
def test_cobs_roundtrip_has_no_zero(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data
    assert len(enc) <= len(data) + len(data) // 254 + 1


def test_frame_layout():
    f = P.encode_frame(P.SET_LEVELS, 0x1234, b"\x01\x02")
    assert f[0] == 0 and f[-1] == 0 and 0 not in f[1:-1]
    body = P.cobs_decode(f[1:-1])
    assert body[:6] == bytes([1, P.SET_LEVELS, 0x34, 0x12, 2, 0]) and body[6:8] == b"\x01\x02"
    assert struct.unpack("<H", body[-2:])[0] == P.crc16_ccitt(body[:-2])


def test_reader_resynchronises_after_garbage_and_counts_it():
    r = P.FrameReader()
    good = [P.encode_frame(P.ACK, i, struct.pack("<HB", i, 0)) for i in range(3)]
    garbage = np.random.default_rng(3).bytes(50).replace(b"\x00", b"\x07")  # seeded: not a valid frame by chance
    stream = garbage + good[0] + b"\x11\x22\x00" + good[1]
    bad = bytearray(good[2])
    bad[5] ^= 0xFF
    stream += bytes(bad)
    frames = []
    for i in range(0, len(stream), 7):  # arriving in small pieces
        frames += r.feed(stream[i:i + 7])
    assert [f.seq for f in frames] == [0, 1]
    assert r.bad_frames >= 3 and r.discarded_bytes > 50


def test_set_levels_payload_roundtrip_and_errors():
    lv = np.arange(156, dtype=np.uint16) * 400
    bank, bits, back = P.parse_set_levels(P.set_levels_payload(lv, 1, 16))
    assert (bank, bits) == (1, 16) and np.array_equal(back, lv)
    _, bits, back8 = P.parse_set_levels(P.set_levels_payload(lv % 256, 0, 8))
    assert bits == 8 and np.array_equal(back8, lv % 256)
    with pytest.raises(P.ProtocolError, match="needs 316 bytes"):
        P.parse_set_levels(P.set_levels_payload(lv, 0, 16)[:-1])


def test_enttec_packet_bytes():
    pkt = dmx.enttec_packet(bytes([10, 20, 30]))
    assert pkt[:4] == bytes([0x7E, 6, 25, 0])  # 24 channels (padded) + start code
    assert pkt[4] == 0 and pkt[5:8] == bytes([10, 20, 30]) and pkt[8:29] == bytes(21) and pkt[-1] == 0xE7
    full = dmx.enttec_packet(bytes(range(256)) * 2)
    assert full[2:4] == bytes([0x01, 0x02]) and len(full) == 4 + 513 + 1
    with pytest.raises(ValueError):
        dmx.enttec_packet(bytes(513))


def test_channel_map_16_bit_two_banks():
    n = 156
    assert dmx.universes_needed(n, 2, 16) == 2 and dmx.universes_needed(n, 1, 16) == 1
    assert dmx.channel_of(0, 0, n, 16) == (0, 1)
    assert dmx.channel_of(155, 0, n, 16) == (0, 311)
    assert dmx.channel_of(0, 1, n, 16) == (0, 313)
    assert dmx.channel_of(100, 1, n, 16) == (1, (256 - 256) * 2 + 1)  # slot 256 starts universe 1
    lv = (np.arange(n) * 300).astype(np.uint16)
    uni = dmx.universe_frames(lv, 1, 2, 16)
    assert len(uni) == 2 and len(uni[0]) == 512
    u, ch = dmx.channel_of(7, 1, n, 16)
    hi, lo = uni[u][ch - 1], uni[u][ch]
    assert (hi << 8) | lo == lv[7]
    assert not any(uni[0][:2 * n])  # bank 0 dark
