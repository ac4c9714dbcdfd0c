"""`lightstage node list`, `topic list/info/hz/echo` against a running graph."""

import json
import os
import re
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

    # ros2 node info: ports, topics, modes, parameters as given or defaulted
    text = cli("node", "info", "sink")
    assert text.startswith("sink  (counting_sink)") and "state: running  ready=True" in text
    assert "frames" in text.split("subscribes:")[1] and "(reliable)" in text
    node = json.loads(cli("node", "info", "src", "--json"))
    assert node["publications"]["frames"] == "frames" and node["params"]["width"] == 64
    assert node["params"]["rate_hz"] == 50.0
    # the launcher's own lines are timestamped records like the nodes'; field values are JSON, not reprs
    out = la.output
    assert re.search(r"^\d\d:\d\d:\d\d\.\d{3} INFO    \[launch\] launch\.ready: graph ready", out, re.M), out
    start = next(line for line in out.splitlines() if "[src] node.start" in line)
    assert 'publishes=["src/log","src/stats","frames"]' in start and "['" not in start, start


def test_topic_errors_are_clear(launch):
    la = launch(GRAPH)
    la.wait_ready()
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "topic", "info", "nope"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and "no topic 'nope' in this graph" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "node", "info", "nope"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and "no node 'nope' in the graph (nodes: sink, src)" in proc.stderr


def test_json_log_lines(launch):
    """LIGHTSTAGE_LOG_FORMAT=json: one JSON object per line, from the nodes and the launcher alike."""
    la = launch(GRAPH, env={"LIGHTSTAGE_LOG_FORMAT": "json"})
    la.wait_ready()
    assert la.stop()[0] == 0
    records = [json.loads(line) for line in la.output.splitlines() if line.startswith("{")]
    events = {(r["node"], r["event"]) for r in records}
    assert {("launch", "launch.ready"), ("src", "node.start"), ("launch", "launch.stopped")} <= events, events
    assert all({"t", "level", "node", "event", "text"} <= set(r) for r in records)
    start = next(r for r in records if r["event"] == "node.start" and r["node"] == "src")
    assert start["publishes"] == ["src/log", "src/stats", "frames"]  # a list, not a string


def test_launch_show_args():
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "launch", "replay", "--show-args"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert "bag:=str  (required)" in proc.stdout and "rate:=float  (default: 0.0)" in proc.stdout


def test_no_graph_running(run_dir):
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "node", "list"], cwd=ROOT, capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 1 and "no running graph found" in proc.stderr
