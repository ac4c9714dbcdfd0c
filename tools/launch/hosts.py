"""A graph across hosts: the primary launcher's rendezvous, its handles on other hosts' nodes, and the
launcher that runs one host's share (``lightstage launch FILE --host NAME``).

One graph, one launcher in charge: the first host of the launch file's
``hosts`` runs the launcher (the *primary*); its control channel and every
node endpoint are tcp on the hosts' addresses, CURVE-encrypted
(``nodes/runtime/gate.py``). Every other host runs a launcher that joins it
over the hosts channel (``messages/control.py``, topic ``hosts``): it says
which launch description it read (a digest: both must be the same), which
endpoints its nodes will bind, answers clock probes, then starts and signals
its nodes for the primary and reports their exits. So the graph-ready
barrier, respawns, ``node list``, ``topic list/hz`` and drop counting are the
single-host ones: every node, wherever it runs, talks to the one launcher.

Clocks: at join the primary measures each host's clock against its own with
:data:`CLOCK_PROBES` round trips and keeps the one of least round-trip time
(offset = host clock - (sent + received) / 2, uncertainty = half that round
trip). Every node's wiring carries the offsets as seen from its own host; a
camera puts the light controller's latch stamp on its own clock with them.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import zmq

from lightstage.messages.control import (HOSTS_TOPIC, TO_HOST, TO_PRIMARY, ClockEcho, ClockProbe, HostAlive, HostBye,
                                         HostJoin, HostSetup, NodeExited, NodeStarted, SignalNodes, SpawnNode,
                                         decode_control, encode_control)
from lightstage.messages.wire import DecodeError, new_pub_id
from lightstage.nodes.runtime.gate import HANDSHAKE_FAILED, HOSTS, Gate, KeyPair, curve_client, curve_server
from lightstage.nodes.runtime.transport import tcp_link_settings
from .graph import free_tcp_port
from .parse import LaunchDescription

CLOCK_PROBES = 16
CLOCK_PERIOD_S = 10.0  # clocks drift: measured again this often (CLOCK_PROBES round trips, one at a time)
HEARTBEAT_S = 1.0
OUTAGE_S = 4.0  # a host unheard this long had its link down; the sockets' heartbeat timeout is the same (see
#              tcp_link_settings): their queues were dropped, so what crossed the link meanwhile is lost


def description_digest(desc: LaunchDescription) -> str:
    """What every host must agree on: the nodes (names, types, parameters, wiring, hosts) and the hosts."""
    nodes = [[d.fqname, d.type, d.params, d.remap, d.delivery, desc.host_of(d)] for d in desc.nodes]
    hosts = [[h.name, h.address, h.port] for h in desc.hosts.values()]
    return hashlib.sha256(json.dumps([nodes, hosts], sort_keys=True, default=str).encode()).hexdigest()[:16]


def clock_estimate(samples: list[tuple[int, int, int]]) -> tuple[int, int]:
    """(offset_ns, uncertainty_ns) of a host's clock against ours from probes ``(sent, host, received)``.

    Of the round trips the shortest bounds the error best: the host read its clock somewhere between our
    ``sent`` and ``received``, so ``offset = host - (sent + received) / 2`` is off by at most half the trip.
    """
    sent, host, received = min(samples, key=lambda s: s[2] - s[0])
    return host - (sent + received) // 2, (received - sent + 1) // 2


class HostsError(RuntimeError):
    """A host that cannot join (wrong description, unknown key, no answer)."""


@dataclass
class HostPeer:
    name: str
    identity: bytes
    binds: dict[str, dict[str, str]]
    pid: int
    offset_ns: int = 0
    uncertainty_ns: int = 0
    last_heard: float = field(default_factory=time.monotonic)
    lost: bool = False
    #: the measuring again: the probe on its way (id, sent_ns), the samples so far, when the next burst starts
    probe: tuple[int, int] | None = None
    samples: list = field(default_factory=list)
    next_burst: float = 0.0
    #: the link's outages, wall-clock [start, end] (end None: still down); a session spanning one lost data
    outages: list = field(default_factory=list)


class RemoteProcess:
    """The primary's handle on a node another host runs: what the supervisor asks of a Popen."""

    def __init__(self, rendezvous: "Rendezvous", host: str, name: str):
        self.rendezvous, self.host, self.name = rendezvous, host, name
        self.pid: int | None = None
        self.returncode: int | None = None
        self.lost = ""  # why, when it counts as exited because its host was lost

    def poll(self) -> int | None:
        self.rendezvous.pump()
        return self.returncode

    def wait(self, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.name, timeout)
            time.sleep(0.02)
        return self.returncode

    def signal(self, sig: int) -> None:
        self.rendezvous.send(self.host, SignalNodes(names=[self.name], signal=int(sig)))


class Rendezvous:
    """The primary's end of the hosts channel."""

    def __init__(self, zctx: zmq.Context, gate: Gate, desc: LaunchDescription, keys: KeyPair):
        self.desc = desc
        self.digest = description_digest(desc)
        self.gate = gate
        self.peers: dict[str, HostPeer] = {}
        self.procs: dict[str, RemoteProcess] = {}
        self.refused: list[str] = []
        self._pub_id = new_pub_id()
        self._seq = itertools.count()
        self._last_beat = 0.0
        self._probe_ids = itertools.count()
        self.clocks_measured: list[str] = []  # hosts measured again since the supervisor last looked
        self.rejoined: list[str] = []  # hosts whose launcher joined again (started anew) since it last looked
        self._setup: tuple[str, str] | None = None
        self._lost_now: list[str] = []
        primary = desc.hosts[desc.primary]
        self.sock = zctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 500)
        self.sock.setsockopt(zmq.MAXMSGSIZE, 16 << 20)
        tcp_link_settings(self.sock)
        self.sock.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a host back from a broken link keeps its id
        curve_server(self.sock, keys, HOSTS)
        gate.watch(self.sock, "hosts")
        self.sock.bind(f"tcp://{primary.address}:{primary.port}")

    @property
    def remote_hosts(self) -> list[str]:
        return [h for h in self.desc.hosts if h != self.desc.primary]

    def send(self, host: str, msg) -> None:
        peer = self.peers.get(host)
        if peer is None or peer.lost:
            return
        try:
            self.sock.send_multipart([peer.identity, *encode_control(msg, source="launcher", pub_id=self._pub_id,
                                                                     seq=next(self._seq), topic=HOSTS_TOPIC)],
                                     zmq.NOBLOCK)
        except zmq.ZMQError:
            pass  # the host's queue is full or it is gone: its heartbeat says which

    def wait_for_hosts(self, timeout_s: float, say) -> None:
        """Until every other host has joined (and its clock is measured); HostsError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        next_note = 0.0
        while set(self.remote_hosts) - set(self.peers):
            now = time.monotonic()
            if now > deadline:
                missing = sorted(set(self.remote_hosts) - set(self.peers))
                raise HostsError(f"hosts {', '.join(missing)} did not join within {timeout_s:g} s"
                                 + (f" (refused: {'; '.join(self.refused)})" if self.refused else ""))
            if now >= next_note:
                for h in sorted(set(self.remote_hosts) - set(self.peers)):
                    say("waiting", f"waiting for host {h} ({self.desc.hosts[h].address}): run `lightstage launch "
                        f"{self.desc.file} --host {h}` there")
                next_note = now + 5.0
            if self.sock.poll(100):
                self._receive(joining=True)
        for peer in self.peers.values():
            self._measure_clock(peer)
            say("joined", f"host {peer.name} joined: clock offset {peer.offset_ns / 1e6:+.3f} ms "
                f"+- {peer.uncertainty_ns / 1e6:.3f} ms", host=peer.name, offset_ns=peer.offset_ns,
                uncertainty_ns=peer.uncertainty_ns)

    def _measure_clock(self, peer: HostPeer, timeout_s: float = 30.0) -> None:
        """The first measurement, before the graph starts: the periodic one (:meth:`_probe_again`), waited for."""
        peer.next_burst = 0.0
        deadline = time.monotonic() + timeout_s
        while peer.name not in self.clocks_measured:
            if time.monotonic() > deadline:
                raise HostsError(f"host {peer.name} joined but did not answer {CLOCK_PROBES} clock probes "
                                 f"within {timeout_s:g} s")
            self.sock.poll(50)
            self.pump()
        self.clocks_measured.remove(peer.name)  # in every node's wiring from the start

    def _refuse(self, why: str) -> None:
        self.refused = [*self.refused[-19:], why]  # the last ones, for the error that says who did not join

    def _receive(self, joining: bool = False) -> None:
        """Handle what is queued."""
        while True:
            try:
                parts = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            ident = bytes(parts[0].buffer)
            who = parts[1].get("User-Id") if len(parts) > 1 else ""
            try:
                msg, _ = decode_control(parts[1:], TO_PRIMARY, topic=HOSTS_TOPIC)
            except DecodeError as exc:
                self._refuse(f"unreadable message from {who or 'an unknown host'}: {exc}")
                continue
            if isinstance(msg, HostJoin):
                self._join(ident, who, msg, joining)
                continue
            peer = next((p for p in self.peers.values() if p.identity == ident), None)
            if peer is None:
                continue
            peer.last_heard = time.monotonic()
            if peer.outages and peer.outages[-1][1] is None:
                peer.outages[-1][1] = time.time()  # the link is back
            if isinstance(msg, ClockEcho) and peer.probe is not None and msg.id == peer.probe[0]:
                peer.samples.append((peer.probe[1], msg.host_ns, time.time_ns()))
                peer.probe = None
            elif isinstance(msg, NodeStarted) and msg.name in self.procs:
                self.procs[msg.name].pid = msg.pid
            elif isinstance(msg, NodeExited) and msg.name in self.procs:
                self.procs[msg.name].returncode = msg.code
            elif isinstance(msg, HostBye):
                self._lose(peer, f"host {peer.name} left: {msg.reason}")

    def _join(self, ident: bytes, who: str, msg: HostJoin, joining: bool) -> None:
        refuse = None
        if msg.host not in self.remote_hosts:
            refuse = f"{msg.host!r} is not one of this graph's other hosts ({', '.join(self.remote_hosts)})"
        elif who != msg.host:
            refuse = f"the key of host {who!r} cannot join as {msg.host!r}"
        elif msg.digest != self.digest:
            refuse = (f"host {msg.host} read a different launch description (digest {msg.digest}, here "
                      f"{self.digest}): run the same file with the same overrides on every host")
        elif joining and msg.host in self.peers:
            refuse = f"host {msg.host} joined already"
        elif not joining and msg.host in self.peers and self.peers[msg.host].pid == msg.pid:
            refuse = f"host {msg.host} joined already"
        elif set(msg.binds) != {d.fqname for d in self.desc.nodes if self.desc.host_of(d) == msg.host}:
            refuse = f"host {msg.host} offered endpoints for {sorted(msg.binds)}, not for its nodes"
        if refuse:
            self._refuse(refuse)
            self.sock.send_multipart([ident, *encode_control(HostBye(reason=f"refused: {refuse}"), source="launcher",
                                                             pub_id=self._pub_id, seq=next(self._seq),
                                                             topic=HOSTS_TOPIC)])
            return
        old = self.peers.get(msg.host)
        self.peers[msg.host] = peer = HostPeer(msg.host, ident, dict(msg.binds), msg.pid)
        if old is not None:  # its launcher was started again: the old one's nodes are gone with it
            if old.identity != ident:  # if the old one still runs, it stops (and its nodes with it)
                self.sock.send_multipart([old.identity, *encode_control(
                    HostBye(reason=f"replaced by the launcher of host {msg.host} that joined now (pid {msg.pid})"),
                    source="launcher", pub_id=self._pub_id, seq=next(self._seq), topic=HOSTS_TOPIC)], zmq.NOBLOCK)
            for p in self.procs.values():
                if p.host == msg.host and p.returncode is None:
                    p.returncode = 255
            peer.offset_ns, peer.uncertainty_ns = old.offset_ns, old.uncertainty_ns  # until measured again
            if self._setup is not None:
                self.send(msg.host, HostSetup(graph_id=self._setup[0], launch_json=self._setup[1]))
            self.rejoined.append(msg.host)

    def _lose(self, peer: HostPeer, why: str) -> None:
        if peer.lost:
            return
        peer.lost = True
        self._lost_now.append(why)
        for p in self.procs.values():
            if p.host == peer.name and p.returncode is None:
                p.returncode, p.lost = 255, why

    def pump(self) -> list[str]:
        """Read the channel, beat the heart, measure clocks; returns why hosts were lost since the last call
        (unheard for their ``link_timeout_s``, or they said they leave)."""
        self._receive()
        now = time.monotonic()
        if now - self._last_beat >= HEARTBEAT_S:
            self._last_beat = now
            for h in self.peers:
                self.send(h, HostAlive())
        for peer in self.peers.values():
            timeout = self.desc.hosts[peer.name].link_timeout_s
            if not peer.lost and now - peer.last_heard > timeout:
                self._lose(peer, f"host {peer.name} unheard for {timeout:g} s")
            silent = now - peer.last_heard
            if silent > OUTAGE_S and not (peer.outages and peer.outages[-1][1] is None):
                peer.outages.append([time.time() - silent, None])
            self._probe_again(peer, now)
        lost, self._lost_now = self._lost_now, []
        return lost

    def _probe_again(self, peer: HostPeer, now: float) -> None:
        """Measure a host's clock again, one probe at a time, without stopping the loop."""
        if peer.lost or now < peer.next_burst:
            return
        if peer.probe is not None and time.time_ns() - peer.probe[1] > 2e9:
            peer.probe = None  # lost with a broken link: the next one
        if len(peer.samples) >= CLOCK_PROBES:
            peer.offset_ns, peer.uncertainty_ns = clock_estimate(peer.samples)
            peer.samples, peer.next_burst = [], now + CLOCK_PERIOD_S
            self.clocks_measured.append(peer.name)
        elif peer.probe is None:
            peer.probe = (next(self._probe_ids), time.time_ns())
            self.send(peer.name, ClockProbe(id=peer.probe[0], sent_ns=peer.probe[1]))

    def links(self) -> dict:
        """Each joined host's link as the ``graph`` query reports it."""
        now = time.monotonic()
        return {p.name: {"heard_s_ago": round(now - p.last_heard, 3), "lost": p.lost,
                         "outages": [list(o) for o in p.outages[-20:]],
                         "clock_offset_ns": p.offset_ns, "clock_uncertainty_ns": p.uncertainty_ns}
                for p in self.peers.values()}

    def setup(self, graph_id: str, launch_json: str) -> None:
        self._setup = (graph_id, launch_json)  # a host that joins again gets it too
        for h in self.peers:
            self.send(h, HostSetup(graph_id=graph_id, launch_json=launch_json))

    def spawn(self, host: str, name: str, type_: str, wiring_json: str) -> RemoteProcess:
        proc = self.procs[name] = RemoteProcess(self, host, name)
        if self.peers[host].lost:
            proc.returncode = 255
        self.send(host, SpawnNode(name=name, type=type_, wiring=wiring_json))
        return proc

    def close(self, reason: str) -> None:
        for h in self.peers:
            self.send(h, HostBye(reason=reason))
        self.sock.close()


# ------------------------------------------------------------------ the other hosts' launcher

def free_endpoints(address: str) -> dict[str, str]:
    return {kind: f"tcp://{address}:{free_tcp_port(address)}" for kind in ("reliable", "lossy")}


class HostLauncher:
    """Runs one host's nodes for the primary (``lightstage launch FILE --host NAME``)."""

    def __init__(self, desc: LaunchDescription, host: str, keys: KeyPair, primary_key: str, run_base: Path, say):
        self.desc, self.host, self.say = desc, host, say
        self.children: dict[str, subprocess.Popen] = {}
        self.run_dir: Path | None = None
        self.base = run_base
        self.stopping = ""
        self._pub_id = new_pub_id()
        self._seq = itertools.count()
        self.zctx = zmq.Context()
        self.sock = self.zctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 500)
        self.sock.setsockopt(zmq.MAXMSGSIZE, 64 << 20)
        tcp_link_settings(self.sock)
        self.sock.setsockopt(zmq.ROUTING_ID, f"{host}#{os.getpid()}".encode())
        self.monitor = self.sock.get_monitor_socket(HANDSHAKE_FAILED)
        curve_client(self.sock, keys, primary_key)
        primary = desc.hosts[desc.primary]
        self.primary_endpoint = f"tcp://{primary.address}:{primary.port}"
        self.sock.connect(self.primary_endpoint)

    def _send(self, msg) -> None:
        try:
            self.sock.send_multipart(encode_control(msg, source=self.host, pub_id=self._pub_id, seq=next(self._seq),
                                                    topic=HOSTS_TOPIC), zmq.NOBLOCK)
        except zmq.ZMQError:
            pass

    def run(self) -> int:
        def on_signal(signum, _frame):
            self.stopping = self.stopping or f"{signal.Signals(signum).name} received"
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        mine = [d.fqname for d in self.desc.nodes if self.desc.host_of(d) == self.host]
        address = self.desc.hosts[self.host].address
        self._send(HostJoin(host=self.host, digest=description_digest(self.desc),
                            binds={n: free_endpoints(address) for n in mine}, pid=os.getpid()))
        self.say("joining", f"host {self.host}: joining the graph's launcher at {self.primary_endpoint} "
                 f"({len(mine)} nodes here)")
        heard = None  # when the primary was last heard (None: not yet)
        last_beat, next_note, code = 0.0, time.monotonic() + 5.0, 0
        timeout = self.desc.hosts[self.host].link_timeout_s
        try:
            while not self.stopping:
                if self.monitor.poll(0):
                    self.monitor.recv_multipart()
                    self.stopping = (f"the launcher at {self.primary_endpoint} refused this host's key or did not "
                                     f"prove allowed/{self.desc.primary}.key (check `lightstage keys list` on both)")
                    code = 1
                    break
                if self.sock.poll(100):
                    heard = time.monotonic()
                    code = self._handle()
                    if code is not None:
                        break
                    code = 0
                self._reap()
                now = time.monotonic()
                if heard is not None and now - last_beat >= HEARTBEAT_S:
                    self._send(HostAlive())
                    last_beat = now
                if heard is None and now >= next_note:
                    self.say("waiting", f"host {self.host}: waiting for the graph's launcher at {self.primary_endpoint}")
                    next_note = now + 5.0
                if heard is not None and now - heard > timeout:
                    self.stopping, code = f"the graph's launcher unheard for {timeout:g} s", 1
        finally:
            self._stop_children()
            self._send(HostBye(reason=self.stopping or "stopped"))
            self.monitor.close()
            self.sock.close()
            self.zctx.term()
            if self.run_dir is not None:
                import shutil
                shutil.rmtree(self.run_dir, ignore_errors=True)
            self.say("stopped", f"host {self.host} stopped: {self.stopping or 'the graph stopped'}")
        return code

    def _handle(self) -> int | None:
        """Handle what the primary sent; an exit code when this host should stop."""
        while True:
            try:
                frames = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return None
            try:
                msg, _ = decode_control(frames, TO_HOST, topic=HOSTS_TOPIC)
            except DecodeError as exc:
                self.say("refused", f"unreadable message from the graph's launcher: {exc}", "warning")
                continue
            if isinstance(msg, ClockProbe):
                self._send(ClockEcho(id=msg.id, sent_ns=msg.sent_ns, host_ns=time.time_ns()))
            elif isinstance(msg, HostSetup):
                self.run_dir = self.base / f"{msg.graph_id}.{self.host}"
                self.run_dir.mkdir(mode=0o700, exist_ok=True)
                (self.run_dir / "launch.json").write_text(msg.launch_json)
                (self.run_dir / "host.json").write_text(json.dumps({"pid": os.getpid(), "host": self.host,
                                                                   "graph_id": msg.graph_id}))
            elif isinstance(msg, SpawnNode):
                self._spawn(msg)
            elif isinstance(msg, SignalNodes):
                for name in msg.names:
                    proc = self.children.get(name)
                    if proc is not None and proc.poll() is None:
                        try:
                            os.killpg(proc.pid, msg.signal)
                        except ProcessLookupError:
                            pass
            elif isinstance(msg, HostBye):
                self.stopping = msg.reason or "the graph stopped"
                return 1 if msg.reason.startswith("refused") else 0

    def _spawn(self, msg: SpawnNode) -> None:
        from lightstage.nodes.runtime.wiring import Wiring
        mine = {d.fqname: d.type for d in self.desc.nodes if self.desc.host_of(d) == self.host}
        if mine.get(msg.name) != msg.type or self.run_dir is None:  # only what this host's launch file says
            self.say("refused", f"the graph's launcher asked for node {msg.name!r} ({msg.type}), which is not one of "
                     f"this host's ({', '.join(f'{n} ({t})' for n, t in sorted(mine.items()))}); refused", "warning")
            self._send(NodeExited(name=msg.name, code=2))
            return
        try:
            wiring = Wiring.from_json(msg.wiring)
        except (ValueError, TypeError, KeyError) as exc:
            self.say("refused", f"unreadable wiring for node {msg.name}: {exc}", "warning")
            self._send(NodeExited(name=msg.name, code=2))
            return
        wiring.run_dir = str(self.run_dir)
        path = self.run_dir / f"{msg.name.replace('/', '.')}.wiring.json"
        path.write_text(wiring.to_json())
        os.chmod(path, 0o600)
        from .supervisor import start_node_process  # (the supervisor imports this module)
        self.children[msg.name] = start_node_process(msg.type, path)
        self._send(NodeStarted(name=msg.name, pid=self.children[msg.name].pid))

    def _reap(self) -> None:
        for name, proc in list(self.children.items()):
            if proc.poll() is not None:
                self._send(NodeExited(name=name, code=proc.returncode))
                del self.children[name]

    def _stop_children(self) -> None:
        for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 2.0)):
            alive = [p for p in self.children.values() if p.poll() is None]
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline and any(p.poll() is None for p in alive):
                time.sleep(0.02)
        self._reap()


def check_clock_pairing(graph, peers: dict[str, HostPeer]) -> None:
    """Refuse a graph whose cameras would pair frames with another host's light states on a clock less
    certain than the light controller's settle time (a frame could then be taken for the wrong state)."""
    from .graph import clocks_seen_from
    desc = graph.description
    problems = []
    for name, gn in graph.nodes.items():
        if gn.spec.type != "camera":
            continue
        here = desc.host_of(gn.decl)
        clocks = clocks_seen_from(here, desc.primary, peers)
        for topic in gn.subs.get("state", ([], ""))[0]:
            for lights in graph.topics[topic].publishers:
                there = desc.host_of(graph.nodes[lights].decl) if lights in graph.nodes else here
                if there == here:
                    continue
                uncertainty_s = clocks[there][1] / 1e9
                settle_s = float(graph.nodes[lights].params.get("settle_s", 0.0))
                if uncertainty_s > settle_s:
                    problems.append(f"camera {name} (host {here}) pairs frames with {lights}'s light states (host "
                                    f"{there}) on clocks known to +-{uncertainty_s * 1e3:.3f} ms, more than its "
                                    f"settle time {settle_s * 1e3:.3f} ms: raise {lights}.settle_s or run them on "
                                    f"one host")
    if problems:
        raise HostsError("; ".join(problems))
