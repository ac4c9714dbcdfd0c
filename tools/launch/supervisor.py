"""Run a wired graph: start, supervise and stop node processes; the launcher's control channel.

* Each node runs as ``python -m nodes.<type> --wiring FILE`` in its own
  process group, with ``PR_SET_PDEATHSIG`` so it exits if the launcher dies.
  Every spawn gets a new secret ``token`` in its wiring file; control
  messages (``messages/control.py``) must carry it.
* ``respawn`` restarts a node with exponential backoff up to ``max_restarts``;
  the death of a ``required`` node stops the whole graph.
* Shutdown escalates per process group: SIGINT, then SIGTERM, then SIGKILL; every SIGINT or SIGTERM the
  launcher receives after its first skips a stage's wait (the first never does, even during a stop the
  graph began itself).
* The graph is *ready* once every node has reported that all subscribers
  wired to it have joined; the launcher then tells every node. A node that is
  not required and ends for good is not waited for: the others are told
  (``PeerGone``) and stop waiting for its joins, before the graph is ready or after.

What tools may ask of a running graph (its query socket) is answered by
:mod:`tools.launch.introspect`; this module only runs the processes.
"""

from __future__ import annotations

import itertools
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import zmq

from lightstage.messages.control import (TO_LAUNCHER, Admit, BindFailed, ClockOffsets, CommandReply, GraphReady, NodeBye,
                                         NodeCommand, NodeHealth, NodeHello, NodeReady, PeerGone, PeerRestarted,
                                         Reconnect, decode_control, encode_control, plain)
from lightstage.messages.wire import DecodeError, new_pub_id
from lightstage.nodes.runtime.gate import CONTROL, Gate, curve_server
from lightstage.nodes.runtime.node import Logger
from lightstage.nodes.runtime.transport import tcp_link_settings
from .graph import Graph, GraphNode, new_endpoints
from .hosts import RemoteProcess
from .registry import write_entry

ESCALATION = ((signal.SIGINT, 2.5), (signal.SIGTERM, 1.5), (signal.SIGKILL, 1.0))
MAX_BACKOFF_S = 10.0
EXIT_BIND_FAILED = 75  # a node that could not bind its endpoint (nodes/runtime/node.py)
MAX_REBINDS = 5


LOG = Logger("launch", "debug")  # the nodes' line format (and LIGHTSTAGE_LOG_FORMAT=json), for the launcher


def say(event: str, text: str, level: str = "info", **fields) -> None:
    LOG.log(level, f"launch.{event}", text, **fields)


def start_node_process(type_name: str, wiring_path: Path) -> subprocess.Popen:
    """A node process of this launcher: its own process group (signalled as one), dying with the launcher."""
    env = dict(os.environ, LIGHTSTAGE_LAUNCHER_PID=str(os.getpid()), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", f"lightstage.nodes.{type_name}", "--wiring", str(wiring_path)]
    return subprocess.Popen(cmd, env=env, start_new_session=True, stdin=subprocess.DEVNULL)


#: a graph not ready this long after its start says which nodes it waits for, then again at this interval (s)
UNREADY_REPORT_S = (10.0, 30.0)


def how_it_ended(code: int) -> str:
    return f"exit code {code}" if code >= 0 else f"signal {signal.Signals(-code).name}"


@dataclass
class NodeProcess:
    gn: GraphNode
    wiring_path: Path
    proc: subprocess.Popen | None = None
    state: str = "pending"  # pending | running | exited | failed
    restarts: int = 0
    ready: bool = False
    started_at: float = 0.0
    next_start: float = 0.0
    exit_codes: list[int] = field(default_factory=list)
    identity: bytes | None = None  # its control socket's routing id, once it said hello with its token
    token: str = ""
    last_stats: dict | None = None
    rebinds: int = 0  # restarts on a new endpoint after a BindFailed
    rebind: bool = False  # it said BindFailed: restart it on a new endpoint
    ended: str = ""  # how its last process ended ("exit code 1", "signal SIGKILL", its host lost)
    restart_pending: str = ""  # how it ended, to tell the others once the new process is ready
    health: tuple[bool, str] = (True, "")  # what its NodeHealth said: can it do its job, and why not

    @property
    def name(self) -> str:
        return self.gn.name


@dataclass
class PendingCommand:
    node: str
    reply: object  # callable(ok, result, error): answers the tool that asked
    deadline: float
    name: str = ""
    timeout_s: float = 0.0


class Supervisor:
    def __init__(self, graph: Graph, *, zctx: zmq.Context | None = None, gate: Gate | None = None,
                 rendezvous=None):
        """``rendezvous`` (a graph across hosts, :mod:`tools.launch.hosts`): the joined hosts, which run their
        nodes for this launcher; then ``zctx`` and ``gate`` are the ones it was opened with."""
        from .introspect import Introspection

        self.graph = graph
        self.zctx = zctx or zmq.Context()
        self.rendezvous = rendezvous
        self.procs: dict[str, NodeProcess] = {}
        self.stopping = False
        self.stop_reason = ""
        self.exit_code = 0
        self.graph_ready = False
        self.ready_at: float | None = None
        self._started_monotonic = self._unready_report_at = float("inf")  # set when the nodes start (_report_unready)
        self.started = time.time()
        self._received = 0  # SIGINT/SIGTERM received (see _impatience)
        self.pending_commands: dict[int, PendingCommand] = {}
        self._ids = itertools.count(1)
        self._pub_id = new_pub_id()
        self._seq = itertools.count()
        self.control_errors = 0  # control messages refused (unreadable, wrong type, wrong token)
        self.admitted: dict[str, str] = {}  # subscribers of attached graphs let through every node's gate
        self.introspection = Introspection(self)
        self.gate: Gate | None = gate  # the control socket's, when nodes of other hosts reach it by tcp

    # ------------------------------------------------------------ setup

    def write_registry(self) -> None:
        write_entry(self.graph.run_dir, {
            "graph_id": self.graph.graph_id, "pid": os.getpid(), "query": self.graph.query,
            "file": self.graph.description.file, "started": self.started, "ready": self.graph_ready,
            "run_dir": self.graph.run_dir,
            "node_types": sorted({d.type for d in self.graph.description.nodes}),
            "attached_to": self.graph.attached.graph_id if self.graph.attached else ""})

    def _open_sockets(self) -> None:
        self.control = self.zctx.socket(zmq.ROUTER)
        self.control.setsockopt(zmq.LINGER, 0)
        if self.graph.control.startswith("tcp://"):  # other hosts' nodes: only the graph's keys get in
            nodes = {n: gn.wiring.curve["public"] for n, gn in self.graph.nodes.items()}
            if self.gate is None:
                self.gate = Gate(self.zctx, nodes, curve=True)
            else:
                self.gate.admit(nodes)
            tcp_link_settings(self.control)
            self.control.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a node back from a broken link keeps its id
            curve_server(self.control, self.graph.launcher_keys, CONTROL)
            self.gate.watch(self.control, "control")
        self.control.bind(self.graph.control)
        self.introspection.open(self.zctx)

    def _spawn(self, np_: NodeProcess) -> None:
        np_.token = secrets.token_hex(16)
        np_.gn.wiring.token = np_.token
        np_.gn.wiring.admitted = {**(np_.gn.wiring.admitted or {}), **self.admitted}
        np_.wiring_path.write_text(np_.gn.wiring.to_json())
        os.chmod(np_.wiring_path, 0o600)
        host = self.graph.description.host_of(np_.gn.decl)
        if self.rendezvous is not None and host != self.graph.description.primary:
            np_.proc = self.rendezvous.spawn(host, np_.name, np_.gn.spec.type, np_.gn.wiring.to_json())
        else:
            np_.proc = start_node_process(np_.gn.spec.type, np_.wiring_path)
        np_.state = "running"
        np_.ready = False
        np_.health = (True, "")  # a new process says its own
        np_.identity = None
        np_.started_at = time.monotonic()

    def _write_description(self) -> None:
        """The graph as run, for the recorder to store with a recording (launch.json)."""
        d = self.graph.description
        texts = {}
        for f in d.files:
            try:
                texts[f] = Path(f).read_text()
            except OSError:
                pass
        desc = {"graph_id": self.graph.graph_id, "file": d.file, "text": texts.get(d.file, ""), "includes": texts,
                "overrides": d.overrides, "transport": d.transport,
                "hosts": self._hosts_as_run(),
                "nodes": {n: {"type": gn.spec.type, "namespace": gn.decl.namespace, "params": gn.params,
                              "publishes": gn.pubs, "subscribes": {p: t for p, (t, _) in gn.subs.items()}}
                          for n, gn in self.graph.nodes.items()},
                "topics": {t: {"schema": i.schema, "publishers": i.publishers,
                               "subscribers": [list(s) for s in i.subscribers]} for t, i in self.graph.topics.items()}}
        a = self.graph.attached
        if a is not None:  # the graph that made the data this one subscribes to, as it was run
            try:
                attached = json.loads((Path(a.run_dir) / "launch.json").read_text())
            except (OSError, ValueError):
                attached = {"graph_id": a.graph_id}
            desc["attached"] = attached
        text = json.dumps(desc, indent=1, default=str)
        (Path(self.graph.run_dir) / "launch.json").write_text(text)
        if self.rendezvous is not None:  # the other hosts' recorders store it with their recordings too
            self.rendezvous.setup(self.graph.graph_id, text)

    def _hosts_as_run(self) -> dict:
        """A graph across hosts: each host's address, nodes and clock offset (the first host's is 0 +- 0)."""
        d = self.graph.description
        peers = self.rendezvous.peers if self.rendezvous is not None else {}
        out = {}
        for h in d.hosts.values():
            p = peers.get(h.name)
            out[h.name] = {"address": h.address,
                           "nodes": sorted(n for n, gn in self.graph.nodes.items() if d.host_of(gn.decl) == h.name),
                           "clock_offset_ns": p.offset_ns if p else 0,
                           "clock_uncertainty_ns": p.uncertainty_ns if p else 0}
        return out

    def start(self) -> None:
        self._started_monotonic = time.monotonic()
        self._unready_report_at = self._started_monotonic + UNREADY_REPORT_S[0]
        self._write_description()
        self._open_sockets()
        for name, gn in self.graph.nodes.items():
            path = Path(self.graph.run_dir) / f"{name.replace('/', '.')}.wiring.json"
            self.procs[name] = NodeProcess(gn, path)
        self.write_registry()
        for np_ in self.procs.values():
            self._spawn(np_)
        say("started", f"graph {self.graph.graph_id}: started {len(self.procs)} nodes from {self.graph.description.file}")

    # ------------------------------------------------------------ loop

    def run(self) -> int:
        """Supervise until the graph stops; return the launcher's exit code."""
        def on_signal(signum, _frame):
            self._received += 1
            self.request_stop(f"{signal.Signals(signum).name} received")
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        poller = zmq.Poller()
        poller.register(self.control, zmq.POLLIN)
        for s in self.introspection.sockets():
            poller.register(s, zmq.POLLIN)
        if self.rendezvous is not None:
            poller.register(self.rendezvous.sock, zmq.POLLIN)
        try:
            while not self.stopping:
                events = dict(poller.poll(100))
                if self.rendezvous is not None:
                    for why in self.rendezvous.pump():
                        say("host_lost", f"{why}: its nodes count as exited", "error")
                    while self.rendezvous.rejoined:
                        self._host_rejoined(self.rendezvous.rejoined.pop(0))
                    if self.rendezvous.clocks_measured:
                        self._clocks_measured()
                if self.control in events:
                    self._handle_control()
                self.introspection.handle(events)
                self._supervise()
                self._expire_commands()
                self._report_unready()
        finally:
            self._shutdown()
        return self.exit_code

    def request_stop(self, reason: str, code: int | None = None) -> None:
        if not self.stopping:
            self.stopping = True
            self.stop_reason = reason
        if code is not None:
            self.exit_code = max(self.exit_code, code)  # a failure seen earlier is not forgotten

    def _supervise(self) -> None:
        now = time.monotonic()
        for np_ in self.procs.values():
            if np_.state == "running" and np_.proc.poll() is not None:
                code = np_.proc.returncode
                np_.exit_codes.append(code)
                np_.ready = False
                np_.identity = None
                decl = np_.gn.decl
                how = getattr(np_.proc, "lost", "") or how_it_ended(code)  # (a node of a lost host: why)
                np_.ended = how
                self._fail_commands_of(np_.name, f"node {np_.name} exited ({how}) before answering")
                remote = isinstance(np_.proc, RemoteProcess)  # its host chose its endpoints: it cannot move
                if ((np_.rebind or code == EXIT_BIND_FAILED) and np_.rebinds < MAX_REBINDS and not self.stopping
                        and not remote):
                    self._move(np_)
                    continue
                if decl.respawn.enabled and np_.restarts < decl.respawn.max_restarts:
                    delay = min(MAX_BACKOFF_S, decl.respawn.backoff_s * (2 ** np_.restarts))
                    np_.state = "pending"
                    np_.next_start = now + delay
                    say("respawn", f"node {np_.name} died ({how}); respawn {np_.restarts + 1}/"
                        f"{decl.respawn.max_restarts} in {delay:.2f} s", "warning", node=np_.name)
                    continue
                np_.state = "exited" if code == 0 else "failed"
                if decl.respawn.enabled:
                    say("gave_up", f"node {np_.name} died ({how}) after {np_.restarts} restarts; not restarting again",
                        "error", node=np_.name)
                else:
                    say("exited", f"node {np_.name} exited ({how})", "info" if code == 0 else "warning", node=np_.name)
                if decl.required:
                    self.request_stop(f"required node {np_.name} exited ({how})", code=0 if code == 0 else 1)
                    return
                elif code != 0:
                    self.exit_code = 1
                if not self.stopping:
                    self._broadcast(self._peer_gone(np_), but=np_.name)  # (a node yet to say hello: at its hello)
                    self._check_ready()
            elif np_.state == "pending" and np_.proc is not None and now >= np_.next_start:
                np_.restarts += 1
                np_.restart_pending = np_.ended
                self._spawn(np_)
        if all(p.state in ("exited", "failed") for p in self.procs.values()):
            self.request_stop("all nodes exited")

    # ------------------------------------------------------------ control channel

    def _handle_control(self) -> None:
        for _ in range(1000):
            try:
                parts = self.control.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            ident = bytes(parts[0].buffer)
            try:
                msg, _ = decode_control(parts[1:], TO_LAUNCHER)
            except DecodeError as exc:
                self._refuse(f"unreadable control message: {exc}")
                continue
            np_ = self.procs.get(msg.name)
            if np_ is None or np_.state != "running" or not secrets.compare_digest(msg.token, np_.token):
                self._refuse(f"{msg.SCHEMA} claiming to be node {msg.name!r} with a token that is not its own")
                continue
            if isinstance(msg, NodeHello):
                np_.identity = ident
                for gone in self._gone():  # ended before this node could hear of it
                    self._send_control(np_, self._peer_gone(gone))
            elif np_.identity != ident and not isinstance(msg, BindFailed):  # that one comes before any hello
                self._refuse(f"{msg.SCHEMA} for node {msg.name!r} from a socket that did not say hello")
                continue
            if isinstance(msg, NodeReady):
                self._node_ready(np_)
            elif isinstance(msg, NodeHealth):
                if (msg.ok, msg.detail) != np_.health:
                    np_.health = (msg.ok, msg.detail)
                    say("health", f"node {np_.name} " + ("can work again" if msg.ok else
                                                         f"cannot do its job: {msg.detail}"),
                        "info" if msg.ok else "warning", node=np_.name)
            elif isinstance(msg, CommandReply):
                pending = self.pending_commands.get(msg.id)
                if pending is None or pending.node != np_.name:
                    self._refuse(f"reply from {msg.name} to a command it was not sent (id {msg.id})")
                    continue
                del self.pending_commands[msg.id]
                pending.reply(msg.ok, msg.result, msg.error)
            elif isinstance(msg, NodeBye):
                np_.ready = False
            elif isinstance(msg, BindFailed):
                if isinstance(np_.proc, RemoteProcess):  # its host chose its endpoints: it cannot be moved
                    say("bind_failed", f"node {np_.name} cannot bind {msg.endpoint} ({msg.error}) on its host, "
                        f"which chose that endpoint; the graph cannot be ready without it: stopping (launch again)",
                        "error", node=np_.name)
                    self.request_stop(f"node {np_.name} cannot bind {msg.endpoint}", code=1)
                    continue
                np_.rebind = True
                say("rebind", f"node {np_.name} cannot bind {msg.endpoint} ({msg.error}); moving it to a new endpoint",
                    "warning", node=np_.name)

    def _refuse(self, why: str) -> None:
        self.control_errors += 1
        if self.control_errors <= 5 or self.control_errors % 100 == 0:
            say("refused", f"refused: {why} ({self.control_errors} refused so far)", "warning")

    def _node_ready(self, np_: NodeProcess) -> None:
        np_.ready = True
        if np_.restart_pending:  # a respawned node, wired again: the others may hold state it lost
            # (said once it is ready, not at its hello: a session captured again at once must reach it)
            self._broadcast(PeerRestarted(node=np_.name, how=np_.restart_pending, subscribes=self._subscribes(np_)),
                            but=np_.name)
            np_.restart_pending = ""
        if self.graph_ready:
            self._send_control(np_, GraphReady())  # a respawned node
        else:
            self._check_ready()

    @staticmethod
    def _subscribes(np_: NodeProcess) -> list[str]:
        return sorted({t for ts, _ in np_.gn.subs.values() for t in ts})

    def _gone(self) -> list[NodeProcess]:
        """The nodes that ended for good (not required, or the graph would be stopping), by name."""
        return [p for _, p in sorted(self.procs.items()) if p.state in ("exited", "failed")]

    def _peer_gone(self, np_: NodeProcess) -> PeerGone:
        return PeerGone(node=np_.name, how=np_.ended, subscribes=self._subscribes(np_))

    def _check_ready(self) -> None:
        """Ready: every node is, but those that ended for good (the others were told, ``PeerGone``)."""
        gone = {p.name: p.ended for p in self._gone()}
        live = [p for p in self.procs.values() if p.name not in gone]
        if self.graph_ready or self.stopping or not live or not all(p.ready for p in live):
            return
        self.graph_ready = True
        self.ready_at = time.monotonic()
        self.write_registry()
        for p in live:
            self._send_control(p, GraphReady())
        unhealthy = {p.name: p.health[1] for p in sorted(live, key=lambda p: p.name) if not p.health[0]}
        say("ready", f"graph ready: {len(live)} nodes, query endpoint {self.graph.query}"
            + ("; not able to work: " + "; ".join(f"{n} ({why})" for n, why in unhealthy.items()) if unhealthy else "")
            + ("; without " + "; ".join(f"{n} (exited, {how})" for n, how in gone.items()) if gone else ""),
            "warning" if unhealthy or gone else "info")

    def _report_unready(self) -> None:
        """A graph that is not ready says, now and then, which nodes it waits for and what it knows of why: without
        it the launcher was silent while a node hung in its start (a device that does not answer)."""
        now = time.monotonic()
        if self.graph_ready or self.stopping or now < self._unready_report_at:
            return
        self._unready_report_at = now + UNREADY_REPORT_S[1]
        up = {n for n, p in self.procs.items() if p.identity is not None}
        waits = []
        for name, p in sorted(self.procs.items()):
            if p.ready or p.state in ("exited", "failed"):
                continue
            if p.state == "pending":
                why = "to be restarted"
            elif p.identity is None:
                why = f"not up {now - p.started_at:.0f} s after its start (importing, opening a device, stuck?)"
            else:
                absent = sorted({s for w in p.gn.wiring.publications for s in w.reliable_subscribers} - up)
                why = (f"up; waits for its subscriber{'s' if len(absent) > 1 else ''} {', '.join(absent)}, not up yet"
                       if absent else "up; its start still running, or its joins not yet confirmed")
            waits.append(f"{name} ({why})")
        say("not_ready", f"graph not ready {now - self._started_monotonic:.0f} s after its start; waiting for "
            + "; ".join(waits), "warning")

    def _clocks_measured(self) -> None:
        """Hosts' clocks measured again: every node gets them as seen from its host (a session records them)."""
        from .graph import clocks_seen_from
        rv, desc = self.rendezvous, self.graph.description
        for host in rv.clocks_measured:
            p = rv.peers[host]
            say("clock", f"host {host}: clock offset {p.offset_ns / 1e6:+.3f} ms +- {p.uncertainty_ns / 1e6:.3f} ms",
                "debug", host=host, offset_ns=p.offset_ns, uncertainty_ns=p.uncertainty_ns)
        rv.clocks_measured.clear()
        for np_ in self.procs.values():
            clocks = clocks_seen_from(desc.host_of(np_.gn.decl), desc.primary, rv.peers)
            np_.gn.wiring.clocks = clocks  # for its respawns
            self._send_control(np_, ClockOffsets(clocks=clocks))

    def _broadcast(self, msg, but: str = "") -> None:
        for p in self.procs.values():
            if p.name != but:
                self._send_control(p, msg)

    def admit(self, users: dict[str, str]) -> None:
        """Let subscribers of an attached graph through every node's reliable gate (now and after respawns)."""
        self.admitted.update(users)
        self._broadcast(Admit(users=dict(users)))

    def _move(self, np_: NodeProcess) -> None:
        """Restart a node that could not bind its endpoint on a new one, and rewire whoever subscribes to it."""
        np_.rebind = False
        np_.rebinds += 1
        self._rewire(np_, new_endpoints(self.graph, np_.name, attempt=np_.rebinds))
        self._spawn(np_)

    def _rewire(self, np_: NodeProcess, new: dict) -> None:
        """``np_`` binds ``new`` from its next start: tell whoever subscribes to it (and the introspection)."""
        old = dict(np_.gn.wiring.bind)
        np_.gn.wiring.bind = new
        for other in self.procs.values():
            touched = False
            for sub in other.gn.wiring.subscriptions:
                if np_.name in sub.publishers:
                    sub.publishers[np_.name] = new["reliable" if sub.mode == "reliable" else "lossy"]
                    touched = True
            if touched and other is not np_:
                other.wiring_path.write_text(other.gn.wiring.to_json())  # for its own respawns
                self._send_control(other, Reconnect(publisher=np_.name, old=old, endpoints=new))
        self.introspection.reconnect(np_.name, old, new)
        say("moved", f"node {np_.name}: new endpoints {new['reliable']}, {new['lossy']}")

    def _host_rejoined(self, host: str) -> None:
        """A host's launcher started again and joined: its nodes (gone with the old one) start there again, on
        the endpoints it chose, whatever their respawn policy (nothing of theirs failed)."""
        peer = self.rendezvous.peers[host]
        for name, binds in peer.binds.items():
            np_ = self.procs[name]
            if np_.state == "running":
                np_.exit_codes.append(np_.proc.returncode if np_.proc.returncode is not None else 255)
            np_.ready, np_.identity = False, None
            self._fail_commands_of(name, f"host {host}'s launcher was restarted")
            self._rewire(np_, dict(binds))
            np_.restart_pending = f"its host {host}'s launcher was restarted"
            np_.restarts += 1
            self._spawn(np_)
        say("rejoined", f"host {host} joined again: its nodes {', '.join(sorted(peer.binds))} start again there",
            "warning", host=host)

    def _send_control(self, np_: NodeProcess, msg) -> bool:
        if np_.identity is None:
            return False
        frames = encode_control(msg, source="launcher", pub_id=self._pub_id, seq=next(self._seq))
        try:
            self.control.send_multipart([np_.identity, *frames], zmq.NOBLOCK)
            return True
        except zmq.ZMQError:
            return False

    def relay_command(self, node: str, name: str, args: dict, timeout_s: float, reply) -> None:
        """Send a command to a node; ``reply(ok, result, error)`` is called with its answer or on timeout."""
        np_ = self.procs.get(node)
        if np_ is None:
            raise KeyError(f"no node {node!r} (nodes: {', '.join(sorted(self.procs))})")
        rid = next(self._ids)
        if not self._send_control(np_, NodeCommand(id=rid, name=name, args=plain(args))):
            raise RuntimeError(f"node {np_.name} is not connected ({np_.state})")
        self.pending_commands[rid] = PendingCommand(np_.name, reply, time.monotonic() + timeout_s, name, timeout_s)

    def _expire_commands(self) -> None:
        now = time.monotonic()
        for rid, pending in list(self.pending_commands.items()):
            if now > pending.deadline:
                del self.pending_commands[rid]
                pending.reply(False, None, f"node {pending.node} did not answer {pending.name!r} within "
                                           f"{pending.timeout_s:.0f} s")

    def _fail_commands_of(self, node: str, why: str) -> None:
        for rid, pending in list(self.pending_commands.items()):
            if pending.node == node:
                del self.pending_commands[rid]
                pending.reply(False, None, why)

    # ------------------------------------------------------------ shutdown

    @staticmethod
    def _signal(p: NodeProcess, sig: int) -> None:
        if isinstance(p.proc, RemoteProcess):
            p.proc.signal(sig)
            return
        try:
            os.killpg(p.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    @property
    def _impatience(self) -> int:
        """Signals after the first: each skips a shutdown stage's wait (a second SIGTERMs now, a third SIGKILLs).
        The first never does, even while the graph stops on its own: its nodes still get their time."""
        return max(self._received - 1, 0)

    def _shutdown(self) -> None:
        say("stopping", f"stopping graph {self.graph.graph_id}: {self.stop_reason}")
        running = [p for p in self.procs.values() if p.proc is not None and p.proc.poll() is None]
        for stage, (sig, wait_s) in enumerate(ESCALATION):
            if stage < min(self._impatience, 2):
                continue
            running = [p for p in running if p.proc.poll() is None]
            if not running:
                break
            for p in running:
                self._signal(p, sig)
            deadline = time.monotonic() + wait_s
            impatience = self._impatience
            while time.monotonic() < deadline and any(p.proc.poll() is None for p in running):
                if self._impatience != impatience:
                    break  # another Ctrl-C: next stage now
                time.sleep(0.02)
            left = [p.name for p in running if p.proc.poll() is None]
            if left and sig != signal.SIGKILL:
                say("escalate", f"{', '.join(left)} still running after {sig.name}; escalating")
        for p in self.procs.values():
            if p.proc is not None:
                try:
                    p.proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    say("stuck", f"node {p.name} (pid {p.proc.pid}) would not die", "error")
                self._signal(p, signal.SIGKILL)  # stragglers of its group, if any
        if self.rendezvous is not None:
            self.rendezvous.close(self.stop_reason)
        self.control.close()
        self.introspection.close()
        if self.gate is not None:
            self.gate.close()
        self.zctx.term()
        shutil.rmtree(self.graph.run_dir, ignore_errors=True)
        say("stopped", f"graph {self.graph.graph_id} stopped")
