"""The recording format: written by our streaming writer, read back by the mcap library."""

import numpy as np
import pytest
from mcap.reader import make_reader

from lightstage.messages.types import Frame
from lightstage.messages.wire import decode, decode_raw, encode
from lightstage.messages.recording import PADDING_OPCODE, expand, open_recording, pack_frames, recover, unpack_frames
from lightstage.nodes.recorder.writer import ALIGN, DirectFile, RecordingWriter


def message(i, size=(64, 64)):
    img = (np.arange(np.prod(size)) * (i + 1) % 65000).astype(np.uint16).reshape(size)
    msg = Frame(camera="cam0", pattern="full", polarization="cross", step=i, exposure_s=0.01, gain=1.0,
                black_level=0.0, white_level=65535.0, bit_depth=16, intrinsics=[1.0] * 9, pose=[0.0] * 16,
                noise={}, radiance_scale=0.0, backend="test", image=img, session="s", capture_ns=1000 + i)
    frames = [bytes(memoryview(f)) if not isinstance(f, bytes) else f
              for f in encode("cam0/frames", msg, seq=i, source="cam0", pub_id=5)]
    return decode_raw(frames)


def test_pack_unpack_is_msgpack_array_of_bin():
    import msgpack
    parts = [b"abc", b"", bytes(70000)]
    data = pack_frames(parts)
    assert msgpack.unpackb(data) == parts  # any msgpack reader understands it
    assert [bytes(p) for p in unpack_frames(data)] == parts
    assert [bytes(p) for p in unpack_frames(msgpack.packb(parts))] == parts  # short length forms too


@pytest.mark.parametrize("io", ["direct", "buffered"])
@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_written_files_read_back_verbatim_with_the_mcap_library(tmp_path, compression, io):
    w = RecordingWriter(tmp_path / "rec", compression=compression, chunk_size=100_000, io=io,
                        metadata={"lightstage": {"software": "test"}},
                        attachments={"launch.json": ("application/json", b"{}")}, stats=lambda: {"written": 7})
    sent = []
    for i in range(7):
        raw, meta = message(i, (64, 64) if i % 2 else (400, 400))  # small ones share chunks, big ones get their own
        w.add(meta.topic, raw.header, raw.payload())
        sent.append(raw)
    w.add_metadata("session:s", {"layout_hash": "abc"}, every_file=True)
    w.close()
    with open(tmp_path / "rec.mcap", "rb") as fh:
        r = make_reader(fh)
        s = r.get_summary()
        assert s.statistics.message_count == 7 and s.statistics.chunk_count >= 4
        msgs = list(r.iter_messages())
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        att = {a.name: a.data for a in r.iter_attachments()}
    assert [m[2].sequence for m in msgs] == list(range(7))
    assert [m[2].log_time for m in msgs] == [1000 + i for i in range(7)]
    for (_, ch, m), raw in zip(msgs, sent):
        assert ch.topic == "cam0/frames" and ch.message_encoding == "msgpack"
        assert ch.metadata["lightstage_schema"] == "Frame"
        got = unpack_frames(m.data)
        assert [bytes(g) for g in got] == [bytes(memoryview(f)) for f in raw.frames[1:]]
        back, _ = decode([b"cam0/frames", *got])
        assert np.array_equal(back.image, decode(raw.frames)[0].image)
    assert meta["session:s"]["layout_hash"] == "abc" and meta["recorder_stats"]["written"] == "7"
    assert att["launch.json"] == b"{}"


def test_split_by_size(tmp_path):
    w = RecordingWriter(tmp_path / "rec", chunk_size=50_000, split_bytes=600_000,
                        metadata={"lightstage": {"software": "test"}})
    for i in range(12):
        raw, meta = message(i, (300, 300))  # 180 kB each
        w.add(meta.topic, raw.header, raw.payload())
    w.close()
    assert len(w.files) >= 3
    files = expand(tmp_path / "rec.mcap")
    assert files == w.files
    rec = open_recording(tmp_path / "rec.mcap")
    assert rec.complete and [m.sequence for m in rec.messages()] == list(range(12))
    assert rec.metadata["lightstage"]["software"] == "test"  # in every file of the set


def test_recover_a_file_cut_short(tmp_path):
    w = RecordingWriter(tmp_path / "rec", chunk_size=20_000)
    for i in range(20):
        raw, meta = message(i, (120, 120))  # 29 kB: one chunk each
        w.add(meta.topic, raw.header, raw.payload())
    # no close: the process "died". Cut the last chunk in half as a kill mid-write would.
    data = (tmp_path / "rec.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:-15_000])
    rec = open_recording(tmp_path / "cut.mcap")
    assert not rec.complete
    readable = [m.sequence for m in rec.messages()]
    assert readable == list(range(19))  # every complete chunk, in order
    counts = recover(tmp_path / "cut.mcap", tmp_path / "fixed.mcap")
    assert counts["messages"] == 19 and counts["chunks"] == 19
    with open(tmp_path / "fixed.mcap", "rb") as fh:
        r = make_reader(fh)
        assert r.get_summary().statistics.message_count == 19
        assert [m[2].sequence for m in r.iter_messages()] == list(range(19))


def test_split_by_duration(tmp_path):
    import time
    w = RecordingWriter(tmp_path / "rec", split_seconds=0.05)
    for i in range(3):
        raw, meta = message(i)
        w.add(meta.topic, raw.header, raw.payload())
        time.sleep(0.06)
    w.close()
    assert len(w.files) == 3
    assert [m.sequence for m in open_recording(tmp_path / "rec.mcap").messages()] == [0, 1, 2]


def test_player_keeps_the_recorded_timing_scaled_by_rate(tmp_path):
    from lightstage.nodes.player.__main__ import PlayerNode
    from lightstage.nodes.player.spec import SPEC
    from lightstage.nodes.runtime import MockContext

    w = RecordingWriter(tmp_path / "rec")
    for i in range(4):  # capture stamps 1 s apart
        raw, meta = message(i)
        raw.header["capture_ns"] = int(1e18) + i * 1_000_000_000
        import msgpack
        payload = [msgpack.packb(raw.header), *raw.payload()[1:]]
        w.add(meta.topic, raw.header, payload)
    w.close()
    params = SPEC.resolve_params({"file": str(tmp_path / "rec.mcap"), "rate": 2.0, "topics": ["*"],
                                  "start_delay_s": 0.0})
    ctx = MockContext(SPEC, "player", params=params)
    node = PlayerNode(ctx, params)
    node.on_start()
    node.on_graph_ready()
    ctx.advance(0.01)
    assert len(ctx.published) == 1
    ctx.advance(0.48)  # t = 0.49 s: the second message is due at 0.5 s (1 s of recording at rate 2)
    assert len(ctx.published) == 1
    ctx.advance(0.02)
    assert len(ctx.published) == 2
    ctx.advance(1.0)
    assert len(ctx.published) == 4
    port, frames = ctx.published[0]
    assert port == "cam0/frames" and len(frames) == 2  # header and the image, verbatim


def test_direct_io_commits_aligned_chunks_and_writes_pixels_from_the_received_buffer(tmp_path):
    from mcap.stream_reader import StreamReader
    w = RecordingWriter(tmp_path / "rec", chunk_size=100_000, io="direct")
    assert w.direct  # this machine's file systems take O_DIRECT; elsewhere the fallback test covers it
    frame_bytes = 0
    for i in range(6):
        raw, meta = message(i, (1024, 1024) if i % 2 else (32, 32))  # 2 MiB frames between small messages
        w.add(meta.topic, raw.header, raw.payload())
        frame_bytes += (i % 2) * 1024 * 1024 * 2
        size = (tmp_path / "rec.mcap").stat().st_size
        # O_DIRECT wrote whole 4 KiB blocks: complete chunks, padded (small messages and a new
        # channel's record wait in memory for the next chunk)
        assert size % ALIGN == 0 and size <= w.position
    # all but at most one block per frame went from the message's own buffer to the disk
    assert w._writer.file.zero_copy_bytes >= frame_bytes - 3 * ALIGN
    cut = (tmp_path / "rec.mcap").read_bytes()  # as a SIGKILL would leave it: no summary
    (tmp_path / "killed.mcap").write_bytes(cut)
    w.close()
    data = (tmp_path / "rec.mcap").read_bytes()
    assert data.endswith(b"\x89MCAP0\r\n")  # the unaligned end went through the page cache, unpadded
    # padding records are there, and mcap's own reader steps over them
    with open(tmp_path / "rec.mcap", "rb") as fh:
        ops = [type(r).__name__ for r in StreamReader(fh, emit_chunks=True).records]
    assert "Chunk" in ops and ops[-1] == "Footer"
    pos, pads = 8, 0
    while pos < len(data) - 8:  # walk the top-level records by their lengths
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        pads += op == PADDING_OPCODE
        pos += 9 + length
    assert pos == len(data) - 8 and pads >= 6
    assert [m.sequence for m in open_recording(tmp_path / "rec.mcap").messages()] == list(range(6))
    killed = open_recording(tmp_path / "killed.mcap")  # the last frame's chunk took the small ones out
    assert not killed.complete and [m.sequence for m in killed.messages()] == list(range(6))


def test_a_refused_direct_write_continues_through_the_page_cache(tmp_path):
    f = DirectFile(tmp_path / "x.bin")
    f.write([b"a" * 5000])  # staged, not yet written
    f._write_out(memoryview(b"b" * 100))  # unaligned: the kernel refuses it with EINVAL
    assert not f.direct
    f.write([b"c" * 10])
    f.end()
    f.close()
    assert (tmp_path / "x.bin").read_bytes() == b"b" * 100 + b"a" * 5000 + b"c" * 10


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_frame_chunks_of_4_mib_and_more_carry_their_crc(tmp_path, compression):
    """Every chunk, a 4 MiB frame's own too, has a non-zero uncompressed CRC-32 that the mcap library's
    reader checks (before, frame chunks >= 4 MiB were written with uncompressed_crc = 0)."""
    import zlib

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    w = RecordingWriter(tmp_path / "rec", compression=compression, io="buffered")
    for i in range(3):
        raw, meta = message(i, (1450, 1450))  # just over 4 MiB of 16-bit pixels
        w.add(meta.topic, raw.header, raw.payload())
    w.close()
    with open(tmp_path / "rec.mcap", "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True, validate_crcs=True).records if isinstance(r, Chunk)]
    big = [c for c in chunks if c.uncompressed_size >= 4 << 20]
    assert len(big) == 3
    for c in big:
        data = c.data if c.compression == "" else __import__("lz4.frame").frame.decompress(c.data)
        assert c.uncompressed_crc != 0 and c.uncompressed_crc == zlib.crc32(data)


def test_a_recorder_started_again_with_the_same_name_keeps_the_earlier_recording(tmp_path):
    from lightstage.nodes.recorder.writer import unused_stem
    stem = tmp_path / "session"
    assert unused_stem(stem) == stem
    (tmp_path / "session.mcap").write_bytes(b"earlier")
    (tmp_path / "session-001.mcap").write_bytes(b"its second file")
    assert unused_stem(stem) == tmp_path / "session.1"
    (tmp_path / "session.1.mcap").write_bytes(b"")
    assert unused_stem(stem) == tmp_path / "session.2"
    assert unused_stem(tmp_path / "sess") == tmp_path / "sess"  # another name's files are not its own
