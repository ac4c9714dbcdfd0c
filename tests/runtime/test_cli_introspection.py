"""`lightstage node list`, `topic list/info/hz/echo` against a running graph."""

import json
import os
import subprocess
import sys

from tests.conftest import ROOT

GRAPH = """\
nodes:
  - name: src
    type: synthetic_source
    params: {count: 0, rate_hz: 50.0, width: 64, height: 48}
  - name: sink
    type: counting_sink
    remap: {frames: /frames}
"""


def cli(*args, timeout=30):
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_introspection_verbs(launch):
    la = launch(GRAPH)
    la.wait_ready()
    nodes = json.loads(cli("node", "list", "--json"))
    assert {n["name"] for n in nodes} == {"src", "sink"}
    assert all(n["state"] == "running" and n["ready"] for n in nodes)
    assert "synthetic_source" in cli("node", "list")

    topics = {t["name"]: t for t in json.loads(cli("topic", "list", "--json"))}
    assert topics["frames"]["type"] == "Frame"
    assert topics["frames"]["publishers"][0]["node"] == "src"
    assert topics["frames"]["publishers"][0]["endpoints"]["reliable"].startswith("ipc://")
    assert {"src/log", "src/stats", "sink/log", "sink/stats"} <= set(topics)

    reports = [json.loads(line) for line in cli("topic", "hz", "frames", "--reports", "3", "--json").splitlines()]
    last = reports[-1]
    assert 25 < last["publish_rate_hz"] < 65, last
    assert last["bandwidth_Bps"] > 0 and last["graph_drops"] == 0

    echoed = json.loads(cli("topic", "echo", "frames", "--count", "1", "--json", "--timeout", "10"))
    assert echoed["schema"] == "Frame" and echoed["image"]["array"] == [48, 64]
    assert echoed["image"]["dtype"] == "<u2"

    info = json.loads(cli("topic", "info", "frames", "--json"))
    assert info["subscribers"][0]["node"] == "sink" and info["subscribers"][0]["mode"] == "reliable"


def test_topic_errors_are_clear(launch):
    la = launch(GRAPH)
    la.wait_ready()
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "topic", "info", "nope"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and "no topic 'nope' in this graph" in proc.stderr


def test_no_graph_running(run_dir):
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "node", "list"], cwd=ROOT, capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 1 and "no running graph found" in proc.stderr
