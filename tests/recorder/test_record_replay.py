"""Recording a live capture and replaying it through the same graph, across real processes."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lightstage.messages.recording import open_recording, recover
from lightstage.nodes.roughness.mapfiles import read_maps
from tests.conftest import ROOT
from lightstage.tools.verbs.bag import summarize
from lightstage.tools.verbs.capture import capture

CAPTURE_AND_RECORD = """\
include:
  - file: {launch}/sim_capture.yaml
    args: {{output_dir: "{out}", resolution: {res}}}
nodes:
  - name: recorder
    type: recorder
    params: {{output_dir: "{rec}", name: session{extra}}}
"""


def record(launch, tmp_path, sessions=1, res=128, topics=None):
    text = CAPTURE_AND_RECORD.format(launch=ROOT / "launch", out=tmp_path / "live", rec=tmp_path / "rec", res=res,
                                     extra=f", topics: {json.dumps(topics)}" if topics else "")
    la = launch(text)
    client = la.wait_ready(60)
    results = [capture(client, maps=True, timeout_s=180) for _ in range(sessions)]
    info = {t["name"]: t for t in client.request("topics")}
    time.sleep(1.2)  # a Stats period, so the publishers' counters are current
    info = {t["name"]: t for t in client.request("topics")}
    rc, _ = la.stop()
    assert rc == 0, la.output[-3000:]
    return results, info


def test_replay_reproduces_the_live_maps_bit_for_bit_on_a_fresh_machine(launch, tmp_path, short_dir):
    (res,), _ = record(launch, tmp_path)
    assert res["status"] == "complete"
    live, _ = read_maps(tmp_path / "live" / res["session"] / "cam0")
    # "another machine": nothing but the recording, an empty table cache, a new run directory
    fresh = {"LIGHTSTAGE_CACHE_DIR": str(tmp_path / "empty-cache"), "LIGHTSTAGE_RUN_DIR": str(short_dir())}
    la = launch(ROOT / "launch" / "replay.yaml", f"bag:={tmp_path / 'rec' / 'session.mcap'}",
                f"output_dir:={tmp_path / 'replayed'}", env=fresh)
    assert la.wait(180) == 0, la.output[-3000:]
    assert "roughness.idle" in la.output  # it ended because the work was done, not on a timer
    assert list((tmp_path / "empty-cache" / "lut").glob("*.npz")), "the table was rebuilt from the recording"
    replayed, side = read_maps(tmp_path / "replayed" / res["session"] / "cam0")
    assert set(replayed) == set(live)
    for name in live:
        assert np.array_equal(live[name], replayed[name], equal_nan=True), name
    assert side["complete"]


def test_recording_holds_every_message_with_publisher_sequence_numbers(launch, tmp_path):
    results, topics = record(launch, tmp_path, sessions=3, res=256)
    assert all(r["status"] == "complete" for r in results)
    info = summarize(tmp_path / "rec" / "session.mcap")
    assert info["complete"] and info["drops_total"] == 0
    assert set(info["sessions"]) == {r["session"] for r in results}
    rec = open_recording(tmp_path / "rec" / "session.mcap")
    for topic in ("cam0/frames", "lights/state", "lights/session", "lights/end", "cam0/notices"):
        published = sum(p["out_msgs"] for p in topics[topic]["publishers"])
        seqs = [m.sequence for m in rec.messages([topic])]
        assert len(seqs) == published, topic
        assert sorted(seqs) == list(range(published)), f"{topic}: gaps in the publisher's sequence"
    assert info["topics"]["cam0/frames"]["messages"] == 42
    # what reprocessing needs is in the file: the layout (in SessionStart), the graph as run, the software
    assert {"launch.json", "launch.yaml"} <= set(rec.attachments)
    graph = json.loads(rec.attachments["launch.json"])
    assert graph["nodes"]["cam0"]["params"]["width"] == 256
    assert rec.metadata["lightstage"]["software"]


def test_bag_cli_info_and_export(launch, tmp_path):
    (res,), _ = record(launch, tmp_path)
    cli = [sys.executable, "-m", "lightstage.tools.cli", "bag"]
    out = subprocess.run([*cli, "info", str(tmp_path / "rec" / "session.mcap"), "--json"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    info = json.loads(out.stdout)
    assert info["sessions"][res["session"]]["status"] == "complete"
    out = subprocess.run([*cli, "export", str(tmp_path / "rec" / "session.mcap"), "--session", res["session"],
                          "--out", str(tmp_path / "export")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    import yaml
    manifest = yaml.safe_load((tmp_path / "export" / "manifest.yaml").read_text())
    assert len(manifest["frames"]) == 14 and manifest["session"] == res["session"]
    assert (tmp_path / "export" / manifest["frames"][0]["file"]).exists()
    bad = subprocess.run([*cli, "export", str(tmp_path / "rec" / "session.mcap"), "--session", "nope",
                          "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "session 'nope' has no SessionStart" in bad.stderr


KILL_GRAPH = """\
nodes:
  - name: src
    type: synthetic_source
    params: {count: 0, rate_hz: 40.0, width: 640, height: 480, content: noise}
  - name: recorder
    type: recorder
    params: {topics: [frames], output_dir: "%s", name: killed, chunk_mb: 0.1}
"""


def test_recorder_killed_with_sigkill_leaves_a_readable_recoverable_file(launch, tmp_path):
    la = launch(KILL_GRAPH % (tmp_path / "rec"))
    client = la.wait_ready(60)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        n = next(n for n in client.request("nodes") if n["name"] == "recorder")
        if ((n.get("stats") or {}).get("extra") or {}).get("written", 0) >= 60:
            break
        time.sleep(0.1)
    os.kill(n["pid"], signal.SIGKILL)  # mid-stream, no chance to finish the file
    la.stop()
    path = tmp_path / "rec" / "killed.mcap"
    from mcap.reader import NonSeekingReader
    seen = 0
    with open(path, "rb") as fh:
        try:
            for _ in NonSeekingReader(fh).iter_messages(log_time_order=False):
                seen += 1
        except Exception:  # the truncated tail
            pass
    assert seen >= 60, "the mcap reader reads the file up to its last complete chunk"
    counts = recover(path, tmp_path / "recovered.mcap")
    assert counts["messages"] == seen and counts["chunks"] == seen  # one frame per chunk here
    rec = open_recording(tmp_path / "recovered.mcap")
    assert rec.complete
    seqs = [m.sequence for m in rec.messages()]
    assert seqs == list(range(seen))
    out = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "bag", "recover", str(path), "-o",
                          str(tmp_path / "cli.mcap")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert json.loads(out.stdout)["messages"] == seen


@pytest.mark.soak
def test_ten_sessions_at_4_megapixels_record_without_drops(launch, tmp_path):
    results, topics = record(launch, tmp_path, sessions=10, res=2048)
    assert all(r["status"] == "complete" for r in results)
    info = summarize(tmp_path / "rec" / "session.mcap")
    assert info["drops_total"] == 0 and info["topics"]["cam0/frames"]["messages"] == 140
    rec = open_recording(tmp_path / "rec" / "session.mcap")
    seqs = sorted(m.sequence for m in rec.messages(["cam0/frames"]))
    assert seqs == list(range(sum(p["out_msgs"] for p in topics["cam0/frames"]["publishers"])))


def test_bag_play_outside_a_launch_file(launch, tmp_path):
    (res,), _ = record(launch, tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "bag", "play", str(tmp_path / "rec" / "session.mcap"),
                           "--rate", "0", "--topics", "lights/*"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "player.done: replayed 16 messages" in proc.stderr  # session, 14 states, end


def test_bag_record_joins_a_running_graph_midstream_and_its_recording_replays(launch, tmp_path):
    from lightstage.tools.client import GraphClient, running_graphs
    la = launch(ROOT / "launch" / "sim_capture.yaml", f"output_dir:={tmp_path / 'live'}", "resolution:=96")
    client = la.wait_ready(60)
    assert capture(client, timeout_s=120)["status"] == "complete"  # before recording: publishers are at seq 14
    gid = client.info["graph_id"]
    log = open(tmp_path / "record.log", "w")
    rec = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "bag", "record",
                            "-o", str(tmp_path / "rec"), "--name", "attached"], cwd=ROOT, stdout=log,
                           stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not any(g["file"] == "<bag record>" and GraphClient(info=g).request("graph")["ready"]
                      for g in running_graphs()):
            assert time.monotonic() < deadline and rec.poll() is None, (tmp_path / "record.log").read_text()
            time.sleep(0.1)
        # the README's workflow: no --graph; capture picks the graph with the light controller and says so
        cli = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "capture", "--maps", "--timeout", "120"],
                             cwd=ROOT, capture_output=True, text=True, timeout=180)
        assert cli.returncode == 0, cli.stderr
        assert f"using graph {gid} (" in cli.stderr and "the one with a light_controller node" in cli.stderr
        res = json.loads(cli.stdout)
        assert res["status"] == "complete" and res["maps"]["cam0"]["complete"]
        attached_id = next(g["graph_id"] for g in running_graphs() if g["attached_to"] == gid)
        assert [r for r, v in res["recorded"].items() if r.endswith(f"@{attached_id}") and v["messages"] > 0]
        assert la.stop()[0] == 0
        assert rec.wait(20) == 0  # the recording ends with the graph it is attached to
    finally:
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
        log.close()
    assert f"the attached graph {gid} ended" in (tmp_path / "record.log").read_text()
    path = tmp_path / "rec" / "attached.mcap"
    info = summarize(path)
    assert info["complete"] and info["drops_total"] == 0 and list(info["sessions"]) == [res["session"]]
    recording = open_recording(path)
    assert [m.sequence for m in recording.messages(["cam0/frames"])] == list(range(14, 28))
    graph = json.loads(recording.attachments["launch.json"])
    assert graph["attached"]["graph_id"] == gid and graph["attached"]["nodes"]["cam0"]["params"]["width"] == 96
    # replayed through the same separator and roughness: the live maps, bit for bit
    la2 = launch(ROOT / "launch" / "replay.yaml", f"bag:={path}", f"output_dir:={tmp_path / 'replayed'}")
    assert la2.wait(180) == 0, la2.output[-3000:]
    live, _ = read_maps(tmp_path / "live" / res["session"] / "cam0")
    replayed, _ = read_maps(tmp_path / "replayed" / res["session"] / "cam0")
    assert set(live) == set(replayed)
    for name in live:
        assert np.array_equal(live[name], replayed[name], equal_nan=True), name


def test_bag_convert_to_foxglove_is_read_back_by_an_independent_reader(launch, tmp_path):
    """`bag convert --to foxglove`: every image a foxglove.RawImage whose schema, encoding and pixels an
    independent MCAP reader (the mcap library, protobuf decoded from the schema in the file) checks against
    the original messages; session metadata and light states as JSON."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from lightstage.messages.wire import decode
    (res,), _ = record(launch, tmp_path, res=64, topics=["*"])
    src = tmp_path / "rec" / "session.mcap"
    out = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "bag", "convert", str(src),
                          str(tmp_path / "fox.mcap"), "--to", "foxglove"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    original = {}  # (topic, log_time) -> decoded message
    for m in open_recording(src).messages():
        original[(m.topic, m.log_time)] = decode([m.topic.encode(), *m.payload()])[0]
    images = json_msgs = 0
    seen_topics = set()
    with open(tmp_path / "fox.mcap", "rb") as f:
        protobuf = DecoderFactory()
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            seen_topics.add(channel.topic)
            if channel.message_encoding == "protobuf":
                decoded = protobuf.decoder_for(channel.message_encoding, schema)(message.data)
                assert schema.name == "foxglove.RawImage" and schema.encoding == "protobuf"
                base, _, field = channel.topic.rpartition("/")
                if (channel.topic, message.log_time) in original:  # a Frame: its image on the topic itself
                    msg, arr = original[(channel.topic, message.log_time)], None
                    arr = msg.image
                else:
                    msg = original[(base, message.log_time)]
                    arr = msg.maps[field] if hasattr(msg, "maps") else getattr(msg, field)
                h, w = arr.shape[:2]
                assert (decoded.width, decoded.height) == (w, h)
                assert decoded.timestamp.ToNanoseconds() == (getattr(msg, "capture_ns", 0) or message.log_time)
                px = np.frombuffer(decoded.data, np.uint8)
                if arr.ndim == 2 and arr.dtype == np.uint16:
                    assert decoded.encoding == "mono16" and decoded.step == 2 * w
                    assert np.array_equal(px.view("<u2").reshape(h, w), arr)
                elif arr.ndim == 2 and arr.dtype.kind == "f":
                    assert decoded.encoding == "32FC1" and decoded.step == 4 * w
                    assert np.array_equal(px.view("<f4").reshape(h, w), arr, equal_nan=True)
                elif arr.ndim == 2 and arr.dtype == np.uint8:
                    assert decoded.encoding == "mono8" and np.array_equal(px.reshape(h, w), arr)
                elif arr.dtype == np.uint16:  # 16-bit RGB: Foxglove shows 8 bits, the high byte
                    assert decoded.encoding == "rgb8" and channel.metadata["lightstage_pixels"] == "16-bit high byte"
                    assert np.array_equal(px.reshape(h, w, 3), (arr >> 8).astype(np.uint8))
                else:  # float RGB: normals (n + 1) / 2, others sRGB-normalised
                    assert decoded.encoding == "rgb8" and decoded.step == 3 * w
                    x = np.nan_to_num(arr.astype(np.float64))
                    if field.endswith("normal"):
                        want = (x + 1) / 2
                    else:
                        white = np.percentile(x[x > 0], 99.5)
                        assert channel.metadata["lightstage_pixels"].startswith("sRGB of value / ")
                        lin = np.clip(x / white, 0, 1)  # IEC 61966-2-1
                        want = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
                    want = np.rint(np.clip(want, 0, 1) * 255)
                    assert np.abs(px.reshape(h, w, 3).astype(int) - want).max() <= 1, channel.topic
                images += 1
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                body = json.loads(message.data)
                assert schema.name.startswith("lightstage.")
                json_msgs += 1
                if schema.name == "lightstage.LightState":
                    lit = original[(channel.topic, message.log_time)]
                    assert body["levels"] == lit.levels.tolist() and body["pattern"] == lit.pattern
                if schema.name == "lightstage.SessionStart":
                    assert body["session"] == res["session"]
    assert images == summary["images"] and json_msgs == summary["json"] > 0
    assert {"cam0/frames", "lights/state", "lights/session", "maps/beckmann_m", "maps/specular_normal",
            "separated/specular"} <= seen_topics, sorted(seen_topics)
    assert images >= 14 + 7 * 2  # every photograph, every separated pattern's images, the maps
