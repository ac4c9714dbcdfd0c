"""A graph across two hosts with real, separate network stacks: two network namespaces joined by a veth pair.

Host ``stage`` (10.77.x.1) runs the lights and the camera and the graph's launcher; host ``compute``
(10.77.x.2) runs the separator, the roughness node and the recorder. Every byte between them crosses the
veth link over tcp, CURVE-encrypted. Each "host" has its own keys folder and run directory, as two
machines would. Needs root (``ip netns``); skipped with the reason where that is not allowed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from lightstage.messages.recording import open_recording
from lightstage.messages.wire import decode
from lightstage.nodes.roughness.mapfiles import read_maps
from lightstage.tools.client import GraphClient, GraphError
from lightstage.tools.verbs.capture import capture
from tests.conftest import ROOT

TAG = f"{os.getpid() % 10000}"
NS = {"stage": f"lsa{TAG}", "compute": f"lsb{TAG}"}
VETH = {"stage": f"lsva{TAG}", "compute": f"lsvb{TAG}"}
SUBNET = 10 + os.getpid() % 200
ADDR = {"stage": f"10.77.{SUBNET}.1", "compute": f"10.77.{SUBNET}.2"}

NODES = """\
nodes:
  - name: lights
    type: light_controller
    required: true
    params: {{backend: sim, pattern_set: isotropic, cameras: [cam0], scene: {{name: orange}}, settle_s: 0.005,
              frame_timeout_s: 5.0}}
  - name: cam0
    type: camera
    params: {{backend: sim, width: 48, height: 48, eye: [0.0, 0.0, 4.0], realtime: true}}
  - name: separator
    type: separator{host}
  - name: roughness
    type: roughness{host}
    params: {{output_dir: "{maps}"}}
  - name: recorder
    type: recorder{host}
    params: {{output_dir: "{rec}", name: session, chunk_mb: 0.01}}  # small chunks: on disk while it runs
"""
HOSTS = """\
hosts:
  stage: {{address: {stage}, port: 7750, link_timeout_s: 120}}
  compute: {{address: {compute}}}
"""


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def netns():
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns)")
    if shutil.which("ip") is None:
        pytest.skip("the ip tool (iproute2) is not installed")
    steps = [("ip", "netns", "add", NS["stage"]), ("ip", "netns", "add", NS["compute"]),
             ("ip", "link", "add", VETH["stage"], "type", "veth", "peer", "name", VETH["compute"])]
    for h in ("stage", "compute"):
        steps += [("ip", "link", "set", VETH[h], "netns", NS[h]),
                  ("ip", "-n", NS[h], "addr", "add", f"{ADDR[h]}/24", "dev", VETH[h]),
                  ("ip", "-n", NS[h], "link", "set", VETH[h], "up"), ("ip", "-n", NS[h], "link", "set", "lo", "up")]
    try:
        for step in steps:
            r = sh(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot make network namespaces here: `{' '.join(step)}`: {r.stderr.strip()}")
        yield
    finally:
        for ns in NS.values():
            sh("ip", "netns", "del", ns)  # the veth pair goes with them


def link(up: bool) -> None:
    r = sh("ip", "-n", NS["stage"], "link", "set", VETH["stage"], "up" if up else "down")
    assert r.returncode == 0, r.stderr


def in_ns(host: str, code: str, env: dict, timeout: float = 60) -> str:
    """Run a Python snippet inside a host's namespace; its stdout."""
    r = subprocess.run(["ip", "netns", "exec", NS[host], sys.executable, "-c", textwrap.dedent(code)],
                       capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout


class HostRun:
    """One host's `lightstage launch`, in its namespace, with its own keys and run directory."""

    def __init__(self, host: str, launch_file: Path, base: Path, args: list[str], log: str = ""):
        self.host = host
        self.env = dict(os.environ, LIGHTSTAGE_KEYS=str(base / f"keys-{host}"),
                        LIGHTSTAGE_RUN_DIR=str(base / f"run-{host}"))
        (base / f"run-{host}").mkdir(exist_ok=True)
        self.log_path = base / (log or f"{host}.log")
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(["ip", "netns", "exec", NS[host], sys.executable, "-m", "lightstage.tools.cli",
                                      "launch", str(launch_file), *args], cwd=ROOT, env=self.env, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()


def make_keys(base: Path) -> None:
    for host in ("stage", "compute"):
        env = dict(os.environ, LIGHTSTAGE_KEYS=str(base / f"keys-{host}"))
        r = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "keys", "init"], env=env, cwd=ROOT,
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    for host, other in (("stage", "compute"), ("compute", "stage")):
        env = dict(os.environ, LIGHTSTAGE_KEYS=str(base / f"keys-{host}"))
        r = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "keys", "allow", other,
                            str(base / f"keys-{other}" / "host.key")], env=env, cwd=ROOT, capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def two_hosts(netns, tmp_path_factory):
    base = tmp_path_factory.mktemp("hosts")
    make_keys(base)
    graph = base / "graph.yaml"
    graph.write_text(HOSTS.format(**ADDR) + NODES.format(host="\n    host: compute", maps=base / "maps",
                                                         rec=base / "rec"))
    stage = HostRun("stage", graph, base, ["--id", f"mh{TAG}"])
    time.sleep(0.5)
    compute = HostRun("compute", graph, base, ["--host", "compute"])
    hosts = {"compute": compute}
    old = os.environ.get("LIGHTSTAGE_RUN_DIR")
    os.environ["LIGHTSTAGE_RUN_DIR"] = stage.env["LIGHTSTAGE_RUN_DIR"]  # the tools run on the first host
    try:
        deadline = time.monotonic() + 60
        client = None
        while client is None:
            try:
                client = GraphClient(f"mh{TAG}")
                client.wait_ready(60)
            except GraphError:
                client = None
                if time.monotonic() > deadline or stage.proc.poll() is not None:
                    raise AssertionError(f"graph across hosts never ready:\n{stage.output}\n{compute.output}")
                time.sleep(0.2)
        hosts = {"client": client, "stage": stage, "compute": compute, "base": base, "graph": graph}
        yield hosts
    finally:
        stage.stop()
        hosts["compute"].stop()
        if old is None:
            os.environ.pop("LIGHTSTAGE_RUN_DIR", None)
        else:
            os.environ["LIGHTSTAGE_RUN_DIR"] = old


def test_maps_across_hosts_equal_a_single_host_run_bit_for_bit(two_hosts, launch, tmp_path):
    client = two_hosts["client"]
    nodes = {n["name"]: n for n in client.request("nodes")}
    assert {n: nodes[n]["host"] for n in nodes} == {"lights": "stage", "cam0": "stage", "separator": "compute",
                                                    "roughness": "compute", "recorder": "compute"}
    # the introspection sees every host: the other host's nodes' Stats reach the launcher, and a tool on the
    # first host watches a topic the other host publishes (CURVE, with the key pair the query socket hands out)
    wait_until(lambda: all(n["stats"] for n in client.request("nodes")), timeout_s=15)
    out = in_ns("stage", f"""
        from lightstage.tools.client import GraphClient
        reader = GraphClient("mh{TAG}").subscribe("separator/stats")
        got = reader.read(10.0)
        print(got[1].source if got else "nothing")
    """, two_hosts["stage"].env)
    assert out.strip() == "separator"
    res = capture(client, session="across", maps=True, timeout_s=120)
    assert res["status"] == "complete" and res["maps"]["cam0"]["complete"], res
    assert res["recorded"]["recorder"]["messages"] > 0, res
    across, _ = read_maps(Path(res["maps"]["cam0"]["folder"]))

    # the same graph on one host (ipc, no hosts), the same session name (the simulator's noise is seeded by it)
    single = tmp_path / "single.yaml"
    single.write_text(NODES.format(host="", maps=tmp_path / "maps", rec=tmp_path / "rec"))
    la = launch(single)
    ref = capture(la.wait_ready(60), session="across", maps=True, timeout_s=120)
    assert ref["status"] == "complete", ref
    alone, _ = read_maps(Path(ref["maps"]["cam0"]["folder"]))
    assert set(across) == set(alone)
    for name in alone:
        assert across[name].dtype == alone[name].dtype and np.array_equal(across[name], alone[name],
                                                                          equal_nan=True), name

    # the clock offset measured at start is in the graph as run, which the other host's recorder keeps
    rec = open_recording(Path(res["recorded"]["recorder"]["file"]))
    hosts = json.loads(rec.attachments["launch.json"])["hosts"]
    assert set(hosts) == {"stage", "compute"}
    assert hosts["stage"]["clock_offset_ns"] == 0
    # one machine's clock seen through a veth pair: the offset is within the round trip's uncertainty
    assert 0 < hosts["compute"]["clock_uncertainty_ns"] < 50e6
    assert abs(hosts["compute"]["clock_offset_ns"]) <= hosts["compute"]["clock_uncertainty_ns"] + 1e6
    # and each session records the clocks at its start, as the light controller's host saw them
    start = next(decode([m.topic.encode(), *m.payload()])[0] for m in rec.messages(["lights/session"]))
    clocks = start.calibration["clocks"]
    assert clocks["host"] == "stage" and clocks["offsets"]["stage"] == [0, 0]
    offset, uncertainty = clocks["offsets"]["compute"]
    assert 0 < uncertainty < 50e6 and abs(offset) <= uncertainty + 1e6


def test_peers_without_a_known_key_are_refused_and_counted(two_hosts):
    client = two_hosts["client"]
    cam = next(n for n in client.request("nodes") if n["name"] == "cam0")
    info = client.request("topic_info", topic="cam0/stats")
    server = next(p["key"] for p in info["publishers"] if p["node"] == "cam0")  # public: anyone may know it
    tools = info["client_keys"]
    # from the other host's network: no key; a key nobody allowed (knowing cam0's public key); and, so that
    # the zeros mean something, the watcher key pair the first host's tools get, on the lossy socket
    out = in_ns("compute", f"""
        import json, time, zmq
        ctx = zmq.Context()
        got = {{}}
        endpoints = (("reliable", {cam['endpoints']['reliable']!r}), ("lossy", {cam['endpoints']['lossy']!r}))
        for label, endpoint in endpoints:
            for kind in ("no key", "unknown key", "watcher"):
                if kind == "watcher" and label == "reliable":
                    continue
                s = ctx.socket(zmq.SUB)
                if kind == "unknown key":
                    s.curve_publickey, s.curve_secretkey = zmq.curve_keypair()
                    s.curve_serverkey = {server!r}.encode()
                elif kind == "watcher":
                    s.curve_publickey, s.curve_secretkey = {tools['public']!r}.encode(), {tools['secret']!r}.encode()
                    s.curve_serverkey = {server!r}.encode()
                s.subscribe(b"")
                s.connect(endpoint)
                got[label + ", " + kind] = s
        deadline, counts = time.monotonic() + 4.0, {{k: 0 for k in got}}
        while time.monotonic() < deadline:
            for k, s in got.items():
                while s.poll(0):
                    s.recv_multipart()
                    counts[k] += 1
            time.sleep(0.05)
        print(json.dumps(counts))
    """, two_hosts["stage"].env)
    counts = json.loads(out)
    assert counts.pop("lossy, watcher") > 0, counts  # cam0 publishes its Stats every second
    assert counts == {k: 0 for k in counts} and len(counts) == 4, counts

    def gate():
        n = next(n for n in client.request("nodes") if n["name"] == "cam0")
        return ((n.get("stats") or {}).get("extra") or {}).get("reliable_gate", {})
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (gate().get("refused", 0) < 2 or
                                           sum(gate().get("handshake_failures", {}).values()) < 4):
        time.sleep(0.2)
    counters = gate()
    assert counters["refused"] >= 2 and "unknown key" in counters["last_refused"], counters  # ZAP said no
    failures = counters.get("handshake_failures", {})
    assert failures.get("reliable", 0) >= 2 and failures.get("lossy", 0) >= 2, counters  # both kinds, both sockets


def test_a_broken_link_loses_that_session_cleanly_and_the_next_one_works(two_hosts):
    client = two_hosts["client"]

    def separator_frames():
        info = client.request("topic_info", topic="cam0/frames")
        return next(s for s in info["subscribers"] if s["node"] == "separator")

    import threading
    result = {}

    def cut_session():
        try:
            result["out"] = capture(client, session="cut", maps=True, timeout_s=120)
        except GraphError as exc:
            result["error"] = str(exc)
    t = threading.Thread(target=cut_session)
    t.start()

    def session_started():
        try:
            return client.command("lights", "result", {"session": "cut"}, timeout_s=5.0)
        except GraphError:  # not yet
            return None
    wait_until(session_started)
    link(False)
    try:
        time.sleep(8)  # longer than the heartbeat timeout (4 s): the hosts drop each other's connections
    finally:
        link(True)
    t.join(120)
    started = {"session": "cut"}
    # the operator hears of it, without waiting out the timeout: the session's maps will not come, and why
    out = result.get("out") or {}
    assert "the link to host compute was down" in (out.get("maps_failed") or {}).get("cam0", ""), result
    # the other host's nodes answer again once their connections are made again (commands sent meanwhile
    # are lost with the link: a tool asks again)
    answer = wait_for_answer(client, "roughness", {"session": started["session"]}, timeout_s=30)
    time.sleep(3)  # whatever of the session was still on its way has come by now
    answer = wait_for_answer(client, "roughness", {"session": started["session"]}, timeout_s=30)
    assert not answer["cameras"], answer  # no maps from a session that lost photographs on the link
    assert not (two_hosts["base"] / "maps" / "cut").exists()

    after = capture(client, session="after", maps=True, timeout_s=120)
    assert after["status"] == "complete" and after["maps"]["cam0"]["complete"], after
    nodes = client.request("nodes")
    assert all(n["state"] == "running" and n["restarts"] == 0 for n in nodes), nodes
    # the lost frames are counted where they were lost, not dropped silently
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not separator_frames()["drops"]:
        time.sleep(0.3)
    assert separator_frames()["drops"] > 0, separator_frames()
    assert "Traceback" not in two_hosts["stage"].output + two_hosts["compute"].output


def wait_until(fn, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while not fn():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.02)


def wait_for_answer(client, node: str, args: dict, timeout_s: float) -> dict:
    """The node's `result`, asked again while its host's connections are being made again."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return client.command(node, "result", args, timeout_s=1.0)
        except GraphError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def test_a_host_whose_launcher_was_killed_joins_again_and_its_nodes_start_again(two_hosts):
    client = two_hosts["client"]
    before = {n["name"]: n for n in client.request("nodes")}
    old = two_hosts["compute"]
    os.kill(old.proc.pid, signal.SIGKILL)  # its nodes die with it (PR_SET_PDEATHSIG)
    old.proc.wait(10)
    two_hosts["compute"] = HostRun("compute", two_hosts["graph"], two_hosts["base"], ["--host", "compute"],
                                   log="compute-again.log")

    def restarted():
        nodes = {n["name"]: n for n in client.request("nodes")}
        return all(nodes[n]["ready"] and nodes[n]["restarts"] == before[n]["restarts"] + 1
                   for n in ("separator", "roughness", "recorder"))
    wait_until(restarted, timeout_s=60)
    assert "joined again" in two_hosts["stage"].output
    res = capture(client, session="again", maps=True, timeout_s=120)
    assert res["status"] == "complete" and res["maps"]["cam0"]["complete"], res
    # the recorder started again next to the recording of its first process, which is kept
    rec = two_hosts["base"] / "rec"
    assert sorted(p.name for p in rec.glob("*.mcap")) == ["session.1.mcap", "session.mcap"]
    assert res["recorded"]["recorder"]["file"].endswith("session.1.mcap")
    first = {decode([m.topic.encode(), *m.payload()])[0].session
             for m in open_recording(rec / "session.mcap").messages(["lights/session"])}
    assert "across" in first  # the sessions before the restart are still there
