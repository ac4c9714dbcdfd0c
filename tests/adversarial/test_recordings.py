"""Damaged and forged recordings through `bag info`, `bag export`, `bag recover` and replay (real files, processes)."""

from __future__ import annotations

import os
import signal
import struct
import threading
import time

import msgpack
import numpy as np
import pytest

from lightstage.messages.recording import open_recording, recover
from lightstage.nodes.recorder.writer import RecordingWriter
from lightstage.nodes.roughness.mapfiles import read_maps
from tests.adversarial.helpers import Graph, chunk_holding_topic, chunk_with, cli, copy, record_session, records
from tests.adversarial.registry import case
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return record_session(tmp_path_factory.mktemp("recorded"))


def replay(bag, tmp_path, *, during=None, timeout_s=150.0):
    """Replay ``bag``; ``during(graph)`` runs beside it. Returns (exit code, output, maps folder or None)."""
    g = Graph(ROOT / "launch" / "replay.yaml", f"bag:={bag}", f"output_dir:={tmp_path / 'replayed'}")
    try:
        if during is not None:
            during(g)
        rc = g.wait(timeout_s)
        out = g.output
    finally:
        g.kill()
    folders = list((tmp_path / "replayed").glob("*/cam0")) if (tmp_path / "replayed").exists() else []
    return rc, out, (folders[0] if folders else None)


def assert_not_silently_wrong(folder, live):
    """Maps a damaged recording gave are the live ones, or say what they miss: never different in silence."""
    if folder is None:
        return "no maps"
    maps, side = read_maps(folder)
    ref, _ = read_maps(live)
    if side["complete"]:
        for name in ref:
            assert np.array_equal(ref[name], maps[name], equal_nan=True), f"{name} differs from the live map"
        return "maps equal the live ones"
    assert side["missing_patterns"], "an incomplete map names what it misses"
    return f"partial maps, missing {side['missing_patterns']}"


def info(path):
    proc = cli("bag", "info", str(path), timeout=60)
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def flip(path, offset, n=1):
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@case("recordings", "one byte flipped inside an lz4-compressed chunk", "`bag info` exit 1 naming the damaged chunk "
      "(CRC or lz4 failure) and its offset; `bag export` exit 1 \"the recording is damaged\" (`--skip-damaged` exports "
      "the rest); replay ends, exit 1, maps equal the live ones or are partial naming what they miss")
def test_lz4_chunk_byte_flipped(recorded, tmp_path):
    bag = copy(recorded["file"], tmp_path / "a.mcap")
    data = bag.read_bytes()
    # the last compressed chunk (notices, states, the end): the first one holds the SessionStart, without which
    # a session cannot be exported at all (`bag export` says so)
    pos, n = [(p, n) for p, op, n in records(bag) if op == 0x06 and b"lz4" in data[p + 9:p + 9 + 40]][-1]
    flip(bag, pos + 9 + n // 2)
    proc = info(bag)
    assert proc.returncode == 1 and "DAMAGED" in proc.stdout and f"@{pos}: chunk skipped" in proc.stdout, proc.stdout
    ex = cli("bag", "export", str(bag), "--session", recorded["session"], "--out", str(tmp_path / "x"))
    assert ex.returncode == 1 and "the recording is damaged" in ex.stderr and "Traceback" not in ex.stderr
    ok = cli("bag", "export", str(bag), "--session", recorded["session"], "--out", str(tmp_path / "y"),
             "--skip-damaged")
    assert ok.returncode == 0 and (tmp_path / "y" / "manifest.yaml").exists(), ok.stderr
    rc, out, folder = replay(bag, tmp_path)
    assert rc == 1 and "player.damaged" in out and "Traceback" not in out
    assert_not_silently_wrong(folder, recorded["live"])


@case("recordings", "2000 bytes flipped inside one frame's pixels", "the frame's chunk fails its CRC: `bag info` "
      "exit 1 names it; replay ends, exit 1, and the maps are partial, naming the lost pattern (they used to differ "
      "from the live ones in 1777 normals with exit 0)")
def test_frame_pixels_flipped(recorded, tmp_path):
    bag = copy(recorded["file"], tmp_path / "f.mcap")
    pos, n = chunk_with(bag, b"\xa5Frame", b"\xa7pattern\xa1x")  # pattern x (without full no map at all)
    flip(bag, pos + 9 + n - 4000, 2000)
    proc = info(bag)
    assert proc.returncode == 1 and "CRC mismatch" in proc.stdout, proc.stdout
    rc, out, folder = replay(bag, tmp_path)
    assert rc == 1 and "player.damaged" in out
    outcome = assert_not_silently_wrong(folder, recorded["live"])
    assert outcome.startswith("partial maps"), outcome


@case("recordings", "the recording truncated at 90 % (no SessionEnd, no index)", "`bag info` exit 0 marking it "
      "\"no index\"; replay ends by itself (the player ends the unended session: `player.unended`), maps of "
      "what the file holds, partial ones naming what they miss")
def test_truncated_at_90_percent(recorded, tmp_path):
    bag = copy(recorded["file"], tmp_path / "t.mcap")
    data = bag.read_bytes()
    # the recorder stores messages as they arrive: the SessionEnd may come before the last frames, so cut
    # before its chunk when that lies earlier (seen in CI: the end survived, frames were lost instead)
    bag.write_bytes(data[:min(int(len(data) * 0.9), chunk_holding_topic(bag, "lights/end"))])
    proc = info(bag)
    assert proc.returncode == 0 and "no index" in proc.stdout, proc.stdout
    rc, out, folder = replay(bag, tmp_path)
    assert "player.unended" in out and "roughness.idle" in out, out[-3000:]
    assert_not_silently_wrong(folder, recorded["live"])


@pytest.mark.parametrize("seed", [1, 2])
@case("recordings", "20 random bytes flipped anywhere in the file (two seeds)", "`bag info`, `bag export` and "
      "replay end without a traceback and within their time; damage reported (exit 1) wherever it hit; maps never "
      "differ silently")
def test_twenty_random_byte_flips(recorded, tmp_path, seed):
    bag = copy(recorded["file"], tmp_path / "r.mcap")
    data = bytearray(bag.read_bytes())
    rng = np.random.default_rng(seed)
    for i in rng.integers(8, len(data) - 8, 20):
        data[i] ^= int(rng.integers(1, 256))
    bag.write_bytes(bytes(data))
    proc = info(bag)
    assert proc.returncode in (0, 1)
    ex = cli("bag", "export", str(bag), "--session", recorded["session"], "--out", str(tmp_path / "x"))
    assert "Traceback" not in ex.stderr
    rc, out, folder = replay(bag, tmp_path)
    assert "Traceback" not in out
    assert_not_silently_wrong(folder, recorded["live"])


@case("recordings", "64 KiB of the file zeroed at 40 %", "the reader skips the zeroed records and "
      "resynchronises at the next chunk: `bag info` exit 1 \"bytes skipped\"; replay ends; maps never differ silently")
def test_region_zeroed(recorded, tmp_path):
    bag = copy(recorded["file"], tmp_path / "z.mcap")
    data = bytearray(bag.read_bytes())
    mid = int(len(data) * 0.4)
    data[mid:mid + (64 << 10)] = bytes(64 << 10)
    bag.write_bytes(bytes(data))
    proc = info(bag)
    assert proc.returncode == 1 and "bytes skipped" in proc.stdout, proc.stdout
    rc, out, folder = replay(bag, tmp_path)
    assert "Traceback" not in out
    assert_not_silently_wrong(folder, recorded["live"])


def rewrite(src, dst, edit_message=None, extra=None):
    """Copy a recording message by message (``edit_message(header, payload)`` may change one), adding ``extra``."""
    rec = open_recording(src)
    dst.parent.mkdir(parents=True, exist_ok=True)
    w = RecordingWriter(dst.with_suffix(""), io="buffered")
    for m in rec.messages():
        payload = [bytes(p) for p in m.payload()]
        header = msgpack.unpackb(payload[0], raw=False)
        if edit_message is not None:
            header, payload = edit_message(header, payload)
        w.add(m.topic, header, [msgpack.packb(header), *payload[1:]])
    if extra is not None:
        extra(w)
    w.close()
    return dst


@case("recordings", "one recorded message whose data is not msgpack", "`bag info` exit 1 counting 1 unreadable "
      "message; replay skips it (`player.bad_message`), ends, exit 1, maps equal the live ones")
def test_message_that_is_not_msgpack(recorded, tmp_path):
    def garbage(w):
        cid = w._channel("cam0/notices", "FrameNotice", 1)
        w._writer.add_message(cid, 1, 1, 0, [b"\x00 not msgpack at all"])
    bag = rewrite(recorded["file"], tmp_path / "g.mcap", extra=garbage)
    proc = info(bag)
    assert proc.returncode == 1 and "1 unreadable message" in proc.stdout, proc.stdout
    rc, out, folder = replay(bag, tmp_path)
    assert rc == 1 and "player.bad_message" in out
    assert assert_not_silently_wrong(folder, recorded["live"]) == "maps equal the live ones"


@case("recordings", "`bag recover` on a file whose frame chunk has the length field 2^62", "the record is skipped "
      "and the reader resynchronises: every other message is kept (it used to keep 10 of 45)")
def test_recover_resynchronises_past_a_huge_length(recorded, tmp_path):
    bag = copy(recorded["file"], tmp_path / "h.mcap")
    total = sum(1 for _ in open_recording(bag).messages())
    pos, n = chunk_with(bag, b"\xa5Frame")
    data = bytearray(bag.read_bytes())
    data[pos + 1:pos + 9] = struct.pack("<Q", 1 << 62)
    bag.write_bytes(bytes(data))
    counts = recover(bag, tmp_path / "h.recovered.mcap")
    assert counts["messages"] == total - 1, (counts, total)  # the frame of that chunk, nothing else
    assert counts["damaged"] == 1
    proc = cli("bag", "recover", str(bag), "-o", str(tmp_path / "cli.mcap"))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr


@case("recordings", "`bag info README.md` (not a recording)", "exit 1: \"…not an MCAP file…\" (it used to print an "
      "empty recording, exit 0)")
def test_bag_info_on_a_text_file(tmp_path):
    proc = info(ROOT / "README.md")
    assert proc.returncode == 1 and "not an MCAP file" in proc.stderr, (proc.stdout, proc.stderr)


@case("recordings", "replay with the separator stalled for 7 s (SIGSTOP) while everything else runs",
      "complete maps, equal to the live ones: a session closes on what its SessionEnd says was delivered, not a "
      "fixed grace after the end (it used to come out \"partial: missing q1, q2\")")
def test_replay_with_a_stalled_separator(recorded, tmp_path):
    def stall(g):
        def run():
            c = g.client()
            pid = next(n["pid"] for n in c.request("nodes") if n["name"] == "separator")
            os.kill(pid, signal.SIGSTOP)
            time.sleep(7.0)
            os.kill(pid, signal.SIGCONT)
        t = threading.Thread(target=run, daemon=True)
        t.start()
    rc, out, folder = replay(recorded["file"], tmp_path, during=stall)
    assert rc == 0, out[-3000:]
    assert assert_not_silently_wrong(folder, recorded["live"]) == "maps equal the live ones"


@case("paths", "a replayed recording whose messages carry the session id `../../x`", "every node refuses those "
      "messages at decoding (`session: session id '../../x' is not allowed`, counted); nothing is written outside "
      "the output folder; the replay ends")
def test_replayed_session_id_that_escapes(recorded, tmp_path):
    def escape(header, payload):
        if header["session"]:
            header = dict(header, session="../../x")
        return header, payload
    bag = rewrite(recorded["file"], tmp_path / "deep" / "e.mcap", edit_message=escape)
    rc, out, folder = replay(bag, tmp_path / "deep" / "d")
    assert folder is None and not (tmp_path / "x").exists() and not (tmp_path / "deep" / "x").exists()
    assert "session id '../../x' is not allowed" in out and "Traceback" not in out
    ex = cli("bag", "export", str(bag), "--session", "../../x", "--out", str(tmp_path / "deep" / "out"))
    assert ex.returncode == 1 and "session id '../../x' is not allowed" in ex.stderr
