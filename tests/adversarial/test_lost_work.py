"""Nodes killed while they hold a session: the session is captured again, or reported lost with the true reason."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from tests.adversarial.helpers import cli, node, wait_for
from tests.adversarial.registry import case
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

SIM = ROOT / "launch" / "sim_capture.yaml"


def respawning_graph(launch, tmp_path, *overrides):
    text = SIM.read_text()
    for name in ("separator", "roughness"):
        text = text.replace(f"  - name: {name}\n    type: {name}\n",
                            f"  - name: {name}\n    type: {name}\n    respawn: {{max_restarts: 3, backoff_s: 0.2}}\n")
    path = tmp_path / "respawning.yaml"
    path.write_text(text)
    la = launch(path, "resolution:=32", f"output_dir:={tmp_path / 'maps'}", *overrides)
    return la, la.wait_ready(60)


def in_background(fn):
    box = {}
    t = threading.Thread(target=lambda: box.update(result=fn()), daemon=True)
    t.start()
    return t, box


@pytest.mark.parametrize("victim", ["separator", "roughness"])
@case("lost work", "SIGKILL of the separator (or the roughness node) in the middle of a session (they respawn)",
      "the light controller hears of the restart (`PeerRestarted`), aborts the session with the true reason (\"node "
      "separator restarted mid-session (signal SIGKILL)…\") and captures it again as `ID.r1`; `capture --maps` "
      "follows and returns the complete maps of the rerun (it used to report \"no 'full' pattern\")")
def test_node_killed_mid_session(launch, tmp_path, victim):
    la, client = respawning_graph(launch, tmp_path, "lights.settle_s:=0.3")
    t, box = in_background(lambda: capture(client, maps=True, timeout_s=120))
    wait_for(lambda: (client.command("lights", "status")["step"] or 0) >= 3, timeout_s=30)
    os.kill(node(client, victim)["pid"], signal.SIGKILL)
    t.join(150)
    res = box["result"]
    assert res["status"] == "complete" and "cam0" in res["maps"] and not res.get("maps_failed"), res
    (rerun,) = res["reruns"]
    assert f"node {victim} restarted mid-session (signal SIGKILL)" in rerun["reason"]
    assert res["session"] == rerun["session"] + ".r1"
    assert res["maps"]["cam0"]["complete"]


@case("lost work", "SIGKILL of the roughness node after its session ended, before it made the maps",
      "`capture --maps` ends at once with `maps_failed`: \"roughness restarted (exit codes [-9]) before making the "
      "maps; they are lost (reprocess the session from its recording…)\", exit 1 (it used to wait for its timeout)")
def test_roughness_killed_before_its_maps(launch, tmp_path):
    la, client = respawning_graph(launch, tmp_path)
    rough = node(client, "roughness")
    os.kill(rough["pid"], signal.SIGSTOP)  # it takes the session in, and makes nothing of it yet
    t, box = in_background(lambda: capture(client, maps=True, timeout_s=120))
    sid = wait_for(lambda: next((k for k in [client.command("lights", "status").get("session")] if k), None) or
                   (box.get("result") or {}).get("session"))
    wait_for(lambda: client.command("lights", "result", {"session": sid})["status"] == "complete", timeout_s=60)
    os.kill(rough["pid"], signal.SIGKILL)
    t.join(90)
    res = box["result"]
    assert res["status"] == "complete" and not res.get("maps"), res
    assert "roughness restarted (exit codes [-9]) before making the maps; they are lost" in \
        res["maps_failed"]["cam0"], res


@case("lost work", "SIGKILL of the separator in the middle of a session, with no respawn (it ends for good)",
      "the launcher tells the others (`PeerGone`); the light controller aborts the session at once with the true "
      "reason (\"node separator ended mid-session (signal SIGKILL) and is not restarted\"), and `capture` reports it "
      "(it used to run the session to its end and call it complete, with no separator to make anything of it)")
def test_node_killed_mid_session_for_good(launch, tmp_path):
    la = launch(SIM, "resolution:=32", f"output_dir:={tmp_path / 'maps'}", "lights.settle_s:=0.3")
    client = la.wait_ready(60)
    t, box = in_background(lambda: capture(client, maps=False, timeout_s=120))
    wait_for(lambda: (client.command("lights", "status")["step"] or 0) >= 2, timeout_s=30)
    os.kill(node(client, "separator")["pid"], signal.SIGKILL)
    t.join(60)
    res = box["result"]
    assert res["status"] == "aborted", res
    assert "node separator ended mid-session (signal SIGKILL) and is not restarted" in res["reason"], res
    assert res["frames_received"] < res["frames_expected"], res  # aborted where it was, not run to its end


@case("lost work", "a session asked for after its camera ended for good (SIGKILL, no respawn)",
      "refused at once: \"camera cam0 (signal SIGKILL) ended and is not restarted: no session can have its frames "
      "(launch the graph again, or leave it out of lights.cameras)\", `capture` exits 1 (it used to wait for the "
      "camera's answer, then time out)")
def test_a_session_needing_a_camera_gone_for_good_is_refused(launch, tmp_path):
    la = launch(SIM, "resolution:=32", f"output_dir:={tmp_path / 'maps'}")
    client = la.wait_ready(60)
    os.kill(node(client, "cam0")["pid"], signal.SIGKILL)
    wait_for(lambda: node(client, "cam0")["state"] == "failed", timeout_s=10)
    t0 = time.monotonic()
    proc = cli("capture", env=dict(os.environ), timeout=60)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "camera cam0 (signal SIGKILL) ended and is not restarted" in proc.stderr, proc.stderr
    assert time.monotonic() - t0 < 10  # not after a ready timeout
