"""Hostile peers against a running capture graph: impersonation, denial of service, path escapes (real processes)."""

from __future__ import annotations

import json
import os
import signal
import socket
import time

import msgpack
import numpy as np
import pytest
import zmq

from lightstage.messages.control import NodeHello, encode_control
from tests.adversarial.helpers import Forger, cli, header_frames, node, rss_mb, wait_for, zmtp_send_subscription
from tests.adversarial.registry import case
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

SIM = ROOT / "launch" / "sim_capture.yaml"


def small_graph(launch, tmp_path, *overrides):
    la = launch(SIM, "resolution:=32", f"output_dir:={tmp_path / 'maps'}", *overrides)
    return la, la.wait_ready(60)


def frame_body(camera="cam0", pattern="full", pol="cross", step=0):
    return {"camera": camera, "pattern": pattern, "polarization": pol, "step": step, "exposure_s": 0.05, "gain": 1.0,
            "black_level": 0.0, "white_level": 65535.0, "bit_depth": 16, "intrinsics": [1.0] * 9,
            "pose": [0.0] * 16, "noise": {}, "radiance_scale": 0.0, "backend": "forger"}


@pytest.mark.parametrize("sid", ["../../x", "/abs/dir"])
@case("paths", "`lightstage capture --maps --session ../../x` (and `/abs/dir`)", "exit 1: \"…session id '../../x' "
      "is not allowed…\"; no session runs; nothing is written anywhere")
def test_capture_session_escapes(launch, tmp_path, sid):
    la, client = small_graph(launch, tmp_path)
    proc = cli("capture", "--maps", "--session", sid, env=dict(os.environ), timeout=60)
    assert proc.returncode == 1 and f"session id {sid!r} is not allowed" in proc.stderr, proc.stderr
    assert not (tmp_path / "maps").exists() or not any((tmp_path / "maps").rglob("*"))
    assert not os.path.exists("/abs/dir") and not (tmp_path.parent / "x").exists()
    assert not (tmp_path.parent.parent / "x").exists()


@case("graph", "forged FrameNotices: a camera dies mid-session and, while its respawn waits out its backoff, "
      "another process, bound at its endpoint, publishes notices for all 14 steps as `cam0`", "refused "
      "(`lights.forged_notice`, counted in `refused_notices`): only the process that answered the SessionStart "
      "speaks for cam0; the session aborts after the frame timeout, naming cam0 (it used to run 14 steps in 28 ms)")
def test_forged_notices(launch, tmp_path):
    # (a camera that is not restarted ends the session at once, PeerGone: the forger's window is a respawn's backoff)
    text = SIM.read_text().replace("  - name: cam0\n    type: camera\n",
                                   "  - name: cam0\n    type: camera\n    respawn: {max_restarts: 1, backoff_s: 60.0}\n")
    (tmp_path / "sim.yaml").write_text(text)
    la = launch(tmp_path / "sim.yaml", "resolution:=32", f"output_dir:={tmp_path / 'maps'}", "lights.settle_s:=0.5",
                "lights.frame_timeout_s:=1.0")
    client = la.wait_ready(60)
    cam = node(client, "cam0")
    started = client.command("lights", "capture", {})
    sid = started["session"]
    wait_for(lambda: (client.command("lights", "status")["step"] or 0) >= 1)
    os.kill(cam["pid"], signal.SIGKILL)
    forger = Forger(cam["endpoints"]["reliable"])
    try:
        forger.wait_for_subscriber("cam0/notices")
        t0 = time.monotonic()
        for step in range(14):
            forger.send(header_frames("cam0/notices", "FrameNotice", {"camera": "cam0", "step": step, "pattern": "",
                                      "polarization": "", "status": "ok", "detail": "", "frame_seq": step},
                                      source="cam0", seq=step, session=sid))
        res = wait_for(lambda: (r := client.command("lights", "result", {"session": sid}))["status"] != "running"
                       and r, timeout_s=30)
        elapsed = time.monotonic() - t0
    finally:
        forger.close()
    assert res["status"] == "aborted" and "no frame from cam0" in res["reason"], res
    assert elapsed > 1.0 and res["frames_received"] < 14
    extra = wait_for(lambda: (node(client, "lights").get("stats") or {}).get("extra", {}).get("refused_notices"))
    assert extra >= 1


@case("graph", "control socket: another process sends `NodeHello` as `lights` (wrong token), an old-style "
      "`{\"op\": \"hello\"}` and `{\"op\": \"reply\", \"id\": [1, 2]}`", "all refused and counted "
      "(`control_errors` 3); commands still reach the real light controller; the launcher keeps running "
      "(it used to redirect `lights`' commands / die with a TypeError)")
def test_control_socket_impersonation(launch, tmp_path, run_dir):
    la, client = small_graph(launch, tmp_path)
    control = client.info["query"].rsplit("/", 1)[0] + "/control"
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.connect(control)
    s.send_multipart(encode_control(NodeHello(name="lights", pid=1, token="guess", endpoints={}), source="lights",
                                    pub_id=1, seq=0))
    s.send_multipart([b"control", msgpack.packb({"op": "hello", "name": "lights"})])
    s.send(msgpack.packb({"op": "reply", "id": [1, 2]}))
    time.sleep(0.5)
    s.close(linger=0)
    ctx.term()
    assert client.request("graph")["control_errors"] == 3
    res = capture(client, maps=True, timeout_s=60)
    assert res["status"] == "complete" and "cam0" in res["maps"]
    assert la.proc.poll() is None


@case("graph", "a subscriber that connects to a camera's reliable socket and never reads (no credentials, or a "
      "wired node's name with a wrong key)", "it fails the ZAP handshake (counted: `reliable_gate.refused`); the "
      "camera never waits for it; the session completes (it used to abort, blaming the camera)")
def test_unwired_reliable_subscriber(launch, tmp_path):
    la, client = small_graph(launch, tmp_path, "lights.frame_timeout_s:=3.0")
    cam = node(client, "cam0")
    ctx = zmq.Context()
    subs = []
    for user, key in ((None, None), (f"{client.info['graph_id']}/separator", "0" * 32)):
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.RCVHWM, 1)
        if user:
            s.plain_username, s.plain_password = user.encode(), key.encode()
        s.subscribe(b"cam0/frames")
        s.connect(cam["endpoints"]["reliable"])
        subs.append(s)
    try:
        for _ in range(2):
            res = capture(client, maps=True, timeout_s=60)
            assert res["status"] == "complete" and res["retries"] == 0, res
        assert [s.poll(100) for s in subs] == [0, 0], "neither got a frame"
    finally:
        for s in subs:
            s.close(linger=0)
        ctx.term()
    gate = wait_for(lambda: (node(client, "cam0").get("stats") or {}).get("extra", {}).get("reliable_gate"))
    # the one without credentials fails the PLAIN handshake before any ZAP request; the wrong key is refused by it
    assert gate["refused"] >= 1 and "is not wired" in gate["last_refused"], gate


@case("graph", "10 MB subscription messages sent to a camera's lossy and reliable sockets by a hand-written "
      "ZMTP peer (five times each)", "the lossy socket drops the connection (subscriptions are limited to 64 KiB), "
      "the reliable one never gets that far (handshake); the camera's memory does not grow (it used to take "
      "0.5-1 GB for good); sessions complete")
def test_huge_subscription(launch, tmp_path):
    la, client = small_graph(launch, tmp_path)
    cam = node(client, "cam0")
    before = rss_mb(cam["pid"])
    for kind in ("lossy", "reliable"):
        for _ in range(5):
            assert zmtp_send_subscription(cam["endpoints"][kind], b"x" * (10 << 20)) == "closed", kind
    grown = rss_mb(cam["pid"]) - before
    assert grown < 50, f"camera memory grew by {grown:.0f} MB"
    assert capture(client, maps=True, timeout_s=60)["status"] == "complete"


@case("graph", "8 frames of 256 MB for an unknown session, from a process at a dead camera's endpoint",
      "refused by ZeroMQ at the separator (its frame limit comes from the largest frame the graph declares: the "
      "camera's 32 x 32 x 3 x 4 bytes + 1 MiB); its memory stays put (it used to hold 2.1 GB)")
def test_oversized_frames(launch, tmp_path):
    la, client = small_graph(launch, tmp_path)
    cam, sep = node(client, "cam0"), node(client, "separator")
    before = rss_mb(sep["pid"])
    os.kill(cam["pid"], signal.SIGKILL)
    forger = Forger(cam["endpoints"]["reliable"])
    try:
        forger.wait_for_subscriber("cam0/frames")
        big = np.zeros(256 << 20, np.uint8)
        for i in range(8):
            forger.send(header_frames("cam0/frames", "Frame", frame_body(step=i), source="cam0", seq=i,
                                      session="ghost", buffers=[({"field": "image", "dtype": "|u1",
                                                                  "shape": [16384, 16384]}, big)]))
        time.sleep(3.0)
    finally:
        forger.close()
    grown = rss_mb(sep["pid"]) - before
    assert grown < 100, f"separator memory grew by {grown:.0f} MB"
    assert node(client, "separator")["state"] == "running"


@case("graph", "forged sequence numbers 2^64-1 and 2^62 on a camera's frames topic", "2^64-1 is refused at decoding "
      "(`seq: must be in [0, 2**63)`, counted); 2^62 counts as one `seq_jumps`, not 4.6e18 drops; Stats keep "
      "flowing (they used to stop encoding)")
def test_forged_sequence_numbers(launch, tmp_path):
    la, client = small_graph(launch, tmp_path)
    cam = node(client, "cam0")
    os.kill(cam["pid"], signal.SIGKILL)
    forger = Forger(cam["endpoints"]["reliable"])
    try:
        forger.wait_for_subscriber("cam0/frames")
        img = ({"field": "image", "dtype": "<u2", "shape": [2, 2]}, bytes(8))
        for seq in ((1 << 64) - 1, 1 << 62):
            forger.send(header_frames("cam0/frames", "Frame", frame_body(), source="cam0", seq=seq, session="",
                                      buffers=[img], pub_id=99))
        time.sleep(2.5)
    finally:
        forger.close()
    c = wait_for(lambda: (node(client, "separator").get("stats") or {}).get("topics", {}).get("cam0/frames"))
    assert c["decode_errors"] >= 1 and c["seq_jumps"] == 1 and c["drops"] < 1000, c
    t0 = node(client, "separator")["stats"]["received"]
    wait_for(lambda: node(client, "separator")["stats"]["received"] > t0, timeout_s=5)  # Stats still come


@case("graph", "20,000 frames of 20,000 unknown sessions", "every one counted (`unknown_session`), at most a few "
      "dozen log lines (rate-limited per event, the rest counted in `log_suppressed`) instead of 20,000 ERROR lines")
def test_unknown_session_flood(launch, tmp_path):
    FLOOD = 20_000
    la, client = small_graph(launch, tmp_path, "separator.start_wait_s:=1.0")
    cam = node(client, "cam0")
    os.kill(cam["pid"], signal.SIGKILL)
    forger = Forger(cam["endpoints"]["reliable"])
    try:
        forger.wait_for_subscriber("cam0/frames")
        img = ({"field": "image", "dtype": "<u2", "shape": [1, 1]}, bytes(2))
        # (20,000 rather than 100,000: the rate limit's window is time, and 20,000 already outlast its burst
        # 2,000 times over; the flood took 22 s of the suite at 100,000)
        for i in range(FLOOD):
            forger.send(header_frames("cam0/frames", "Frame", frame_body(step=i), source="cam0", seq=i,
                                      session=f"ghost{i}", buffers=[img]))
        extra = wait_for(lambda: (e := (node(client, "separator").get("stats") or {}).get("extra", {})).get(
            "unknown_session", 0) >= FLOOD and e, timeout_s=120, poll_s=0.5)
    finally:
        forger.close()
    lines = [ln for ln in la.output.splitlines() if "separator.unknown_session" in ln]
    assert len(lines) < 60, f"{len(lines)} log lines"
    assert extra["log_suppressed"]["separator.unknown_session"] >= FLOOD - 60


@case("graph", "tcp graph: a camera crashes and, during its respawn backoff, another process binds its port",
      "the respawned camera reports `BindFailed`; the launcher moves it to a new port and rewires its subscribers "
      "(`Reconnect`); the next session completes (it used to give up)")
def test_tcp_port_taken_during_respawn(launch, tmp_path):
    graph = f"""\
transport: tcp
include:
  - file: {SIM}
    args: {{resolution: 32, output_dir: "{tmp_path / 'maps'}"}}
"""
    path = tmp_path / "tcp.yaml"
    path.write_text(graph)
    # respawn for the camera, by override of its declaration: rewrite the included file's node
    text = SIM.read_text().replace("  - name: cam0\n    type: camera\n",
                                   "  - name: cam0\n    type: camera\n    respawn: {max_restarts: 3, backoff_s: 2.0}\n")
    (tmp_path / "sim.yaml").write_text(text)
    path.write_text(graph.replace(str(SIM), str(tmp_path / "sim.yaml")))
    la = launch(path)
    client = la.wait_ready(60)
    cam = node(client, "cam0")
    port = int(cam["endpoints"]["reliable"].rsplit(":", 1)[1])
    os.kill(cam["pid"], signal.SIGKILL)
    squatter = socket.socket()
    squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    deadline = time.monotonic() + 2
    while True:
        try:
            squatter.bind(("127.0.0.1", port))
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    squatter.listen()
    try:
        wait_for(lambda: "new endpoints" in la.output, timeout_s=30)
        client.wait_ready(30)
        wait_for(lambda: node(client, "cam0")["ready"], timeout_s=30)
        res = capture(client, maps=True, timeout_s=90)
    finally:
        squatter.close()
    assert res["status"] == "complete", res
    assert "cannot bind" in la.output and "Traceback" not in la.output


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to make a folder owned by another user")
@case("graph", "the run directory's base (`<dir>/lightstage-<uid>`) made beforehand by another user",
      "`lightstage launch` and `node list` refuse it: exit 1 \"…belongs to uid 4321, not to this user…\" (it used to "
      "be adopted after a chmod)")
def test_run_dir_owned_by_another_user(run_dir):
    base = run_dir / f"lightstage-{os.getuid()}"
    base.mkdir(mode=0o700)
    os.chown(base, 4321, 4321)
    for args in (("launch", str(SIM), "--id", "x"), ("node", "list")):
        proc = cli(*args, env=dict(os.environ), timeout=30)
        assert proc.returncode == 1 and "belongs to uid 4321, not to this user" in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    assert not any(base.iterdir())


def test_cases_are_json_clean():
    """The registry's rows render (a malformed row would break the generated table)."""
    from tests.adversarial.table import render
    assert json.dumps(render())
