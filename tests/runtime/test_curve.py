"""CURVE on a tcp graph's sockets (nodes/runtime/gate.py, transport.py), the clock estimate of a graph across
hosts, and its launch-file and key checks, on real sockets and real processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import zmq

from lightstage.messages.types import Log
from lightstage.nodes.runtime.gate import Gate, KeyPair
from lightstage.nodes.runtime.transport import Counters, Publisher, SeqTracker, Subscription
from lightstage.nodes.runtime.wiring import SubWiring
from lightstage.tools.launch import LaunchError, load
from lightstage.tools.launch.graph import clocks_seen_from
from lightstage.tools.console_screenshot import free_port
from lightstage.tools.launch.hosts import HostPeer, clock_estimate
from tests.conftest import ROOT

LOCAL = {"reliable": "tcp://127.0.0.1:*", "lossy": "tcp://127.0.0.1:*"}


def log(text):
    return Log(level="info", event="e", text=text, fields={})


class CurvePublisher:
    """A node's two publishing sockets with its own key pair; ``admitted`` on the reliable one, ``watchers``
    also on the lossy one."""

    def __init__(self, admitted: dict[str, str], watchers: dict[str, str] | None = None):
        self.ctx = zmq.Context()
        self.keys = KeyPair.new()
        self.gate = Gate(self.ctx, admitted, curve=True, watchers=watchers)
        self.pub = Publisher(self.ctx, LOCAL, source="pub", pub_id=1, hwm=100, counters=Counters(), gate=self.gate,
                             curve=self.keys)
        self.pub.add_topic("t", "Log", [])

    def send(self, text: str) -> None:
        self.pub.service_joins()
        self.pub.publish("t", log(text), should_stop=lambda: False, join_timeout_s=1.0, on_join_timeout=lambda *a: 0)

    def close(self) -> None:
        self.pub.close(0)
        self.gate.close()
        self.ctx.destroy(0)


def subscriber(mode: str, endpoint: str, server_key: str, keys: KeyPair | None):
    ctx = zmq.Context()
    gate = Gate(ctx, {}, curve=True) if keys else None
    sub = Subscription(ctx, SubWiring("in", ["t"], mode, publishers={"pub": endpoint},
                                      server_keys={"pub": server_key} if keys else {}),
                       subscriber="sub", hwm=100, counters=Counters(), tracker=SeqTracker(), curve=keys, gate=gate)
    return ctx, gate, sub


def drain(subs, seconds: float, send) -> dict:
    got = {name: 0 for name in subs}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        send()
        for name, sub in subs.items():
            got[name] += len(sub.receive(lambda *a: None))
        time.sleep(0.05)
    return got


def test_only_wired_keys_get_through_and_the_rest_are_counted():
    wired, watcher, stranger = KeyPair.new(), KeyPair.new(), KeyPair.new()
    node = CurvePublisher({"graph/sub": wired.public}, watchers={"tools": watcher.public})
    opened = []
    try:
        eps = node.pub.endpoints
        cases = {
            "wired on reliable": ("reliable", eps["reliable"], wired),
            "watcher on reliable": ("reliable", eps["reliable"], watcher),
            "watcher on lossy": ("latest", eps["lossy"], watcher),
            "stranger on reliable": ("reliable", eps["reliable"], stranger),
            "stranger on lossy": ("latest", eps["lossy"], stranger),
            "no key on reliable": ("reliable", eps["reliable"], None),
            "no key on lossy": ("latest", eps["lossy"], None),
        }
        subs = {}
        for name, (mode, endpoint, keys) in cases.items():
            ctx, gate, sub = subscriber(mode, endpoint, node.keys.public, keys)
            opened.append((ctx, gate, sub))
            subs[name] = sub
        got = drain(subs, 3.0, lambda: node.send("x"))
        assert got["wired on reliable"] > 0 and got["watcher on lossy"] > 0, got
        assert all(got[name] == 0 for name in cases if name not in ("wired on reliable", "watcher on lossy")), got
        counters = node.gate.counters()
        assert counters["refused"] >= 3  # the watcher on reliable and the stranger twice: keys ZAP did not know
        assert "unknown key" in counters["last_refused"]
        assert counters["handshake_failures"]["reliable"] >= 1 and counters["handshake_failures"]["lossy"] >= 1
    finally:
        for ctx, gate, sub in opened:
            sub.close()
            if gate:
                gate.close()
            ctx.destroy(0)
        node.close()


def test_a_publisher_that_cannot_prove_the_wired_key_is_not_heard():
    keys = KeyPair.new()
    ctx = zmq.Context()
    plain = ctx.socket(zmq.PUB)  # no key at all
    plain_port = plain.bind_to_random_port("tcp://127.0.0.1")
    impostor = ctx.socket(zmq.PUB)  # CURVE, but not the key the wiring names
    impostor.curve_server = True
    impostor.curve_publickey, impostor.curve_secretkey = zmq.curve_keypair()
    impostor_port = impostor.bind_to_random_port("tcp://127.0.0.1")
    expected = KeyPair.new().public
    opened = [subscriber("latest", f"tcp://127.0.0.1:{port}", expected, keys) for port in (plain_port, impostor_port)]
    try:
        from lightstage.messages.wire import encode
        frames = encode("t", log("forged"), seq=0, source="pub", pub_id=1)
        got = drain({i: s for i, (_, _, s) in enumerate(opened)}, 3.0,
                    lambda: (plain.send_multipart(frames), impostor.send_multipart(frames)))
        assert got == {0: 0, 1: 0}
        for _, gate, _ in opened:
            assert gate.counters()["handshake_failures"]["port in"] >= 1, gate.counters()
    finally:
        for c, gate, sub in opened:
            sub.close()
            gate.close()
            c.destroy(0)
        plain.close(0)
        impostor.close(0)
        ctx.term()


def test_the_clock_estimate_keeps_the_shortest_round_trip():
    truth = 5_000_000  # the host's clock is 5 ms ahead
    samples = []
    for i, (out_ns, back_ns) in enumerate([(900_000, 100_000), (60_000, 40_000), (300_000, 2_000_000)]):
        sent = 1_000_000_000 * (i + 1)
        samples.append((sent, sent + out_ns + truth, sent + out_ns + back_ns))
    offset, uncertainty = clock_estimate(samples)
    assert uncertainty == 50_000  # half of the shortest trip (100 us)
    assert abs(offset - truth) <= uncertainty
    assert offset - truth == (60_000 - 40_000) // 2  # the asymmetry of that trip is what is left


def test_offsets_are_seen_from_each_host():
    peers = {"b": HostPeer("b", b"", {}, 0, offset_ns=3_000, uncertainty_ns=100),
             "c": HostPeer("c", b"", {}, 0, offset_ns=-2_000, uncertainty_ns=50)}
    assert clocks_seen_from("a", "a", peers) == {"a": [0, 0], "b": [3_000, 100], "c": [-2_000, 50]}
    assert clocks_seen_from("b", "a", peers) == {"a": [-3_000, 100], "b": [0, 0], "c": [-5_000, 150]}


@pytest.mark.parametrize("text, message", [
    ("hosts: {a: {address: 127.0.0.1}}\nnodes:\n  - {name: n, type: counting_sink, host: b}\n",
     "runs on host 'b', which the launch file does not declare"),
    ("transport: ipc\nhosts: {a: {address: 127.0.0.1}}\nnodes:\n  - {name: n, type: counting_sink}\n",
     "a graph across hosts runs on tcp"),
    ("hosts: {a: {port: 5}}\nnodes:\n  - {name: n, type: counting_sink}\n", "needs 'address'"),
])
def test_launch_file_hosts_are_checked(tmp_path, text, message):
    path = tmp_path / "g.yaml"
    path.write_text(text)
    with pytest.raises(LaunchError) as err:
        load(path)
    assert any(message in p for p in err.value.problems), err.value.problems


def cli(*args, env, timeout=60):
    return subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_keys_and_a_host_with_another_description_is_refused(tmp_path, run_dir):
    """Two hosts on loopback: the joining launcher read a different launch file, so the first refuses it,
    and both say why."""
    env = {h: dict(os.environ, LIGHTSTAGE_KEYS=str(tmp_path / f"keys-{h}")) for h in ("a", "b")}
    for h in ("a", "b"):
        assert cli("keys", "init", env=env[h]).returncode == 0
    again = cli("keys", "init", env=env["a"])
    assert again.returncode == 1 and "already holds a host key pair" in again.stderr
    bad = cli("keys", "allow", "b", "not-a-key", env=env["a"])
    assert bad.returncode == 1 and "neither a host.key file nor a 40-character" in bad.stderr
    public_b = cli("keys", "show", env=env["b"]).stdout.strip()
    assert cli("keys", "allow", "b", public_b, env=env["a"]).returncode == 0  # by its text
    assert cli("keys", "allow", "a", str(tmp_path / "keys-a" / "host.key"), env=env["b"]).returncode == 0
    assert public_b in cli("keys", "list", env=env["a"]).stdout
    port = free_port()  # (a pid-derived port could be an ephemeral port some socket holds)
    text = ("hosts:\n  a: {address: 127.0.0.1, port: %d}\n  b: {address: 127.0.0.1}\nnodes:\n"
            "  - {name: src, type: synthetic_source, params: {count: %d}}\n"
            "  - {name: sink, type: counting_sink, host: b}\n")
    (tmp_path / "a.yaml").write_text(text % (port, 10))
    (tmp_path / "b.yaml").write_text(text % (port, 11))
    # the joining host first: it waits for the first host's launcher, which then refuses it at once
    joining = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "launch", str(tmp_path / "b.yaml"),
                                "--host", "b"], cwd=ROOT, env=env["b"], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        first = cli("launch", str(tmp_path / "a.yaml"), "--join-timeout", "4", env=env["a"], timeout=30)
        out, _ = joining.communicate(timeout=30)
    finally:
        if joining.poll() is None:
            joining.kill()
    assert joining.returncode == 1 and "read a different launch description" in out, out
    assert first.returncode == 1
    assert "did not join within 4 s" in first.stderr and "read a different launch description" in first.stderr


def test_a_public_key_that_begins_with_a_dash_is_allowed_by_its_text(tmp_path):
    """About one Z85 key in 82 begins with '-' (CI drew one): argparse took it for an option and refused the
    command. The key after the name is taken verbatim; a key of 40 characters outside Z85 is refused."""
    public = next(p for p in (zmq.curve_keypair()[0].decode() for _ in range(100_000)) if p.startswith("-"))
    env = dict(os.environ, LIGHTSTAGE_KEYS=str(tmp_path / "keys"))
    mangled = cli("keys", "allow", "b", public[:20], env=env)  # what an unquoted key's '$' or '&' leaves
    assert mangled.returncode == 1 and "in single quotes" in mangled.stderr
    assert not (tmp_path / "keys").exists(), "a refused key makes no folder"
    allowed = cli("keys", "allow", "b", public, env=env)
    assert allowed.returncode == 0, allowed.stderr
    assert f"b  {public}" in cli("keys", "list", env=env).stdout
    assert cli("keys", "allow", "c", "--", public, env=env).returncode == 0  # the usual '--' still works
    not_z85 = cli("keys", "allow", "d", "~" * 40, env=env)
    assert not_z85.returncode == 1 and "neither a host.key file nor a 40-character Z85" in not_z85.stderr
    two = cli("keys", "allow", "d", public, public, env=env)
    assert two.returncode == 1 and "takes one key after the host's name, got 2" in two.stderr
    none = cli("keys", "allow", "d", env=env)
    assert none.returncode == 1 and "got 0" in none.stderr


def test_the_primary_measures_a_joined_hosts_clock_and_measures_it_again(tmp_path, monkeypatch):
    """The hosts channel on loopback: a host whose clock runs 3 ms ahead joins (over CURVE, with its host key),
    the primary measures the offset to within its uncertainty; the host's clock then jumps to 7 ms ahead and
    the next measurement follows."""
    import threading

    from lightstage.messages.control import (HOSTS_TOPIC, TO_HOST, ClockEcho, ClockProbe, HostJoin,
                                             decode_control, encode_control)
    from lightstage.nodes.runtime.gate import curve_client
    from lightstage.tools.launch import hosts as hosts_mod
    from lightstage.tools.launch.hosts import Rendezvous, description_digest

    port = free_port()
    path = tmp_path / "g.yaml"
    path.write_text("hosts:\n  a: {address: 127.0.0.1, port: %d}\n  b: {address: 127.0.0.1}\nnodes:\n"
                    "  - {name: sink, type: counting_sink, host: b}\n" % port)
    desc = load(path)
    primary_keys, host_keys = KeyPair.new(), KeyPair.new()
    ctx = zmq.Context()
    gate = Gate(ctx, {}, curve=True, hosts={"b": host_keys.public})
    rv = Rendezvous(ctx, gate, desc, primary_keys)
    ahead_ns = [3_000_000]
    stop = threading.Event()

    def host_b():
        c = zmq.Context()
        s = c.socket(zmq.DEALER)
        curve_client(s, host_keys, primary_keys.public)
        s.connect(f"tcp://127.0.0.1:{port}")
        binds = {"sink": {"reliable": "tcp://127.0.0.1:1", "lossy": "tcp://127.0.0.1:2"}}
        s.send_multipart(encode_control(HostJoin(host="b", digest=description_digest(desc), binds=binds,
                                                 pid=os.getpid()), source="b", pub_id=1, seq=0, topic=HOSTS_TOPIC))
        seq = 1
        while not stop.is_set():
            if not s.poll(20):
                continue
            msg, _ = decode_control(s.recv_multipart(), TO_HOST, topic=HOSTS_TOPIC)
            if isinstance(msg, ClockProbe):
                s.send_multipart(encode_control(ClockEcho(id=msg.id, sent_ns=msg.sent_ns,
                                                          host_ns=time.time_ns() + ahead_ns[0]),
                                                source="b", pub_id=1, seq=seq, topic=HOSTS_TOPIC))
                seq += 1
        s.close(0)
        c.term()

    t = threading.Thread(target=host_b, daemon=True)
    t.start()
    try:
        rv.wait_for_hosts(20, lambda *a, **k: None)
        peer = rv.peers["b"]
        assert peer.uncertainty_ns < 20e6 and abs(peer.offset_ns - 3_000_000) <= peer.uncertainty_ns
        assert gate.counters()["accepted"] >= 1
        ahead_ns[0] = 7_000_000
        monkeypatch.setattr(hosts_mod, "CLOCK_PERIOD_S", 0.0)
        peer.next_burst = 0.0
        deadline = time.monotonic() + 20
        while "b" not in rv.clocks_measured:
            assert time.monotonic() < deadline, "never measured again"
            rv.sock.poll(20)
            rv.pump()
        assert abs(peer.offset_ns - 7_000_000) <= peer.uncertainty_ns
    finally:
        stop.set()
        t.join(5)
        rv.close("done")
        gate.close()
        ctx.destroy(0)
