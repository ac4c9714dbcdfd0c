"""The node process: an event loop around a node's logic.

A node type is a :class:`NodeLogic` subclass plus a :class:`NodeSpec`. Its
``__main__`` calls :func:`main`, which reads the wiring, binds and connects
the sockets, and dispatches:

* ``on_message(port, msg, meta)`` for each received message,
* ``on_command(name, args)`` for commands relayed by the launcher
  (``lightstage capture`` ...), returning a result dict,
* timers set with ``ctx.call_later`` / ``ctx.call_every``,
* ``on_graph_ready()`` once every node of the graph is connected,
* ``on_stop()`` on shutdown (SIGINT/SIGTERM, launcher death, ``ctx.stop``).

Handlers run one at a time in the main thread; an exception in a handler is
logged as ``node.handler_error`` and the node keeps running. Work too long for
a handler (the maps of a session) goes to ``ctx.run_in_background(job, done)``:
``job()`` runs on the node's worker thread, one job at a time in order, while
the main thread keeps answering commands and messages; ``done(result, error)``
then runs in the main thread. A job never publishes or logs through ``ctx``
(the sockets belong to the main thread); it can leave progress in an attribute
that a handler or timer reads.

Python's cyclic garbage collector would now and then stop a node for a full
collection, which walks every object the process holds: 30-50 ms in a light
controller or camera (~45 000 objects, most of them its imported modules),
~170 ms in a node that imported numba, long enough to stall a capture step
(measured with three 4 MP cameras: such a pause in the light controller made
a 31 ms step). So the runner collects once and then freezes what the process
holds (``gc.freeze``: later collections skip those objects) where a node has
just settled: after ``on_start``, once the graph is ready, and whenever a
handler or background job imported modules (a compiled kernel loaded, a
simulator's scene at the first session), which the process then keeps.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import heapq
import itertools
import json
import os
import queue
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable

import zmq

from lightstage.messages.control import (TO_NODE, Admit, BindFailed, ClockOffsets, CommandReply, GraphReady, NodeBye,
                                        NodeCommand, NodeHealth, NodeHello, NodeReady, NodeShutdown, PeerGone,
                                        PeerRestarted, Reconnect,
                                        decode_control, encode_control, plain)
from lightstage.messages.types import Log, Stats
from lightstage.messages.wire import DecodeError, EncodeError, Message, Meta, new_pub_id
from .gate import Gate, KeyPair, curve_client
from .spec import NodeSpec, ParamError, resolve_topic
from .transport import BindError, Counters, PublishAborted, Publisher, SeqTracker, Subscription, tcp_link_settings
from .wiring import PubWiring, Wiring

LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}
EXIT_BIND_FAILED = 75  # EX_TEMPFAIL: the launcher restarts the node on a new endpoint
SHUTDOWN_GRACE_S = 1.8  # a node exits within 2 s of SIGINT/SIGTERM, stuck or not


class CommandError(Exception):
    """Raised by ``on_command`` for an unknown or invalid command (sent back to the caller)."""


class NodeLogic:
    """Base class of a node's logic. Override the hooks you need."""

    def __init__(self, ctx: "Context", params: dict[str, Any]):
        self.ctx = ctx
        self.params = params

    def on_start(self) -> None: ...

    def on_graph_ready(self) -> None: ...

    def on_message(self, port: str, msg: Message, meta: Meta) -> None: ...

    def on_command(self, name: str, args: dict) -> dict:
        raise CommandError(f"{self.ctx.name} has no command {name!r}")

    def on_peer_restarted(self, node: str, how: str, subscribes: list[str]) -> None:
        """Another node of the graph was restarted and lost what it held (``how``: how it ended)."""

    def on_peer_gone(self, node: str, how: str, subscribes: list[str]) -> None:
        """Another node of the graph ended for good (``how``); the graph goes on without it."""

    def on_stop(self) -> None: ...

    def stats_extra(self) -> dict:
        return {}


class Logger:
    """Structured logging: one line per record on stderr, and a ``Log`` message.

    Warnings and errors are rate-limited per event code: at most
    :attr:`BURST` of one event per :attr:`WINDOW_S`; the rest are counted
    (``suppressed``, in the node's Stats) and summarised in one record when
    the window has passed, so a flood of bad input is a few lines, not
    100,000.
    """

    BURST = 10
    WINDOW_S = 10.0

    def __init__(self, name: str, level: str, sink: Callable[[str, str, str, dict], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.name = name
        self.threshold = LEVELS[level]
        self.sink = sink
        self.clock = clock
        self.json = os.environ.get("LIGHTSTAGE_LOG_FORMAT") == "json"
        self.counts = {k: 0 for k in LEVELS}
        self.suppressed: dict[str, int] = {}  # event -> records not printed, in all
        self._windows: dict[str, list] = {}  # event -> [window start, printed in it, suppressed in it]

    def log(self, level: str, event: str, text: str = "", **fields) -> None:
        self.counts[level] += 1
        if LEVELS[level] < self.threshold:
            return
        if LEVELS[level] >= LEVELS["warning"] and not self._allow(level, event):
            return
        self._emit(level, event, text, fields)

    def _allow(self, level: str, event: str) -> bool:
        now = self.clock()
        w = self._windows.get(event)
        if w is None or now - w[0] >= self.WINDOW_S:
            if w is not None and w[2]:
                self._emit(level, event, f"{w[2]} more {event} records in {now - w[0]:.0f} s were not printed "
                           f"(counted in the node's stats)", {"suppressed": w[2]})
            self._windows[event] = w = [now, 0, 0]
        if w[1] < self.BURST:
            w[1] += 1
            return True
        w[2] += 1
        self.suppressed[event] = self.suppressed.get(event, 0) + 1
        return False

    def _emit(self, level: str, event: str, text: str, fields: dict) -> None:
        stamp = time.strftime("%H:%M:%S", time.localtime()) + f".{int(time.time() * 1000) % 1000:03d}"
        if self.json:
            line = json.dumps({"t": time.time(), "level": level, "node": self.name, "event": event,
                               "text": text, **fields}, default=str)
        else:
            extra = " ".join(f"{k}={_fmt(v)}" for k, v in fields.items())
            line = f"{stamp} {level.upper():7s} [{self.name}] {event}: {text}" + (f" ({extra})" if extra else "")
        # one write per record: the launcher and its nodes share the terminal or log file, unbuffered
        # (PYTHONUNBUFFERED), and print() would write the newline apart, letting another process's record in
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
        if self.sink is not None:
            self.sink(level, event, text, fields)

    def debug(self, event, text="", **f): self.log("debug", event, text, **f)
    def info(self, event, text="", **f): self.log("info", event, text, **f)
    def warning(self, event, text="", **f): self.log("warning", event, text, **f)
    def error(self, event, text="", **f): self.log("error", event, text, **f)


def _fmt(v) -> str:
    """A field value as logfmt writes it: a plain word bare, anything else as JSON (quoted strings, lists
    and objects), never a Python repr."""
    if isinstance(v, str) and v and not any(c.isspace() or c in '"=\\' for c in v):
        return v
    if isinstance(v, (tuple, set, frozenset)):
        v = list(v)
    return json.dumps(v, default=str, separators=(",", ":"), ensure_ascii=False)


class Timer:
    def __init__(self, due: float, fn: Callable[[], None], period: float | None):
        self.due, self.fn, self.period, self.cancelled = due, fn, period, False

    def cancel(self) -> None:
        self.cancelled = True


class Context:
    """What a node's logic sees of the runtime (the mock in ``mock.py`` offers the same)."""

    name: str
    namespace: str
    log: Logger

    def publish(self, port: str, msg: Message) -> int: raise NotImplementedError
    def next_seq(self, port: str) -> int:
        """The sequence number the next message published on ``port`` will carry."""
        raise NotImplementedError
    def publish_raw(self, port: str, frames: list) -> None: raise NotImplementedError
    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Timer: raise NotImplementedError
    def call_every(self, period_s: float, fn: Callable[[], None]) -> Timer: raise NotImplementedError
    def stop(self, reason: str = "", code: int = 0) -> None:
        """Stop the node; ``code`` becomes the process's exit code (non-zero: it failed)."""
        raise NotImplementedError
    def topic(self, port: str) -> str: raise NotImplementedError

    def clock(self, source: str) -> tuple[int, int]:
        """``(offset_ns, uncertainty_ns)``: how far the clock of node ``source``'s host is ahead of this node's
        (0, 0 on one host): subtract the offset from that node's wall-clock stamps to put them on this host's
        clock. A graph across hosts measures it at start and again every few seconds."""
        raise NotImplementedError

    def host_clocks(self) -> dict:
        """A graph across hosts: ``{"host": this node's host, "offsets": {host: [offset_ns, uncertainty_ns]}}``
        as seen from it (what a session records); empty on one host."""
        raise NotImplementedError

    def subscribed_topics(self, port: str) -> list[str]: raise NotImplementedError

    def run_in_background(self, job: Callable[[], Any], done: Callable[[Any, BaseException | None], None]) -> None:
        """Run ``job()`` off the main thread (one job at a time, in order); then ``done(result, error)`` in it."""
        raise NotImplementedError

    def set_health(self, ok: bool, detail: str = "") -> None:
        """Say whether the node can do its job (a camera without its device cannot); the launcher shows it."""
        raise NotImplementedError

    def stay_awake(self, until: float) -> None:
        """Poll without sleeping until ``until`` (:meth:`monotonic` seconds; 0 or a time past ends it): a
        message expected before then is read as it arrives, not once the sleeping thread is woken (~0.1 ms
        later on these machines). Costs a core's time while it lasts: for windows of a few milliseconds."""
        raise NotImplementedError

    def now_ns(self) -> int:
        return time.time_ns()

    def monotonic(self) -> float:
        return time.monotonic()

    @property
    def stopping(self) -> bool:
        return False


class GcPauses:
    """The pauses of the garbage collections Python starts by itself in this process (a ``gc.callbacks``
    observer; the runner's own collections to settle the heap are counted apart), for the node's Stats."""

    def __init__(self):
        self.collections = [0, 0, 0]  # per generation
        self.longest_ms = 0.0
        self.over_5_ms = 0
        self.settles = 0
        self.settling = False
        self._t0 = 0.0

    def observe(self, phase: str, info: dict) -> None:
        if self.settling:
            return
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        ms = (time.perf_counter() - self._t0) * 1e3
        self.collections[info["generation"]] += 1
        self.longest_ms = max(self.longest_ms, ms)
        self.over_5_ms += ms > 5

    def summary(self) -> dict:
        return {"frozen": gc.get_freeze_count(), "settles": self.settles, "collections": list(self.collections),
                "longest_pause_ms": round(self.longest_ms, 2), "pauses_over_5_ms": self.over_5_ms}


class NodeRunner(Context):
    """Runs one node: sockets, event loop, stats, signals, supervision hooks."""

    def __init__(self, spec: NodeSpec, logic_cls: type[NodeLogic], wiring: Wiring):
        self.spec = spec
        self.wiring = wiring
        self.name = wiring.name
        self.namespace = wiring.namespace
        self.params = spec.resolve_params(wiring.params)
        self.counters = Counters()
        self.tracker = SeqTracker()
        self.started = time.monotonic()
        self._stopping = False
        self._publish_grace_until = 0.0
        self._stop_reason = ""
        self._exit_code = 0
        self._timers: list[tuple[float, int, Timer]] = []
        self._tick = itertools.count()
        self._awake_until = 0.0  # stay_awake
        self._in_log_publish = False
        self._ready_sent = False
        self._graph_ready = False
        self.handler_errors = 0
        self.control_errors = 0  # control messages refused (unreadable or not for a node)
        self._control_pub_id = new_pub_id()
        self._control_seq = itertools.count()
        self.log = Logger(self.name, self.params["log_level"], sink=self._publish_log)
        self.zctx = zmq.Context()
        self.publisher: Publisher | None = None
        self.subs: list[Subscription] = []
        self.control: zmq.Socket | None = None
        self.gate: Gate | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._jobs: queue.SimpleQueue | None = None  # started with the first background job
        self._settled_modules = 0  # len(sys.modules) at the last _settle_heap
        self._gc = GcPauses()
        gc.callbacks.append(self._gc.observe)
        self._finished: queue.SimpleQueue = queue.SimpleQueue()
        self._health = (True, "")
        self._launcher_pid = int(os.environ.get("LIGHTSTAGE_LAUNCHER_PID", "0") or 0)
        self._ports: dict[str, PubWiring] = {p.port: p for p in wiring.publications}
        self.logic = logic_cls(self, self.params)

    # ---------------------------------------------------------- Context API

    def topic(self, port: str) -> str:
        try:
            return self._ports[port].topic
        except KeyError:
            raise KeyError(f"{self.name} has no publication port {port!r}") from None

    def clock(self, source: str) -> tuple[int, int]:
        host = self.wiring.hosts.get(source)
        offset, uncertainty = self.wiring.clocks.get(host, (0, 0)) if host else (0, 0)
        return int(offset), int(uncertainty)

    def host_clocks(self) -> dict:
        if not self.wiring.hosts:
            return {}
        offsets = {h: list(v) for h, v in self.wiring.clocks.items()}
        return {"host": self.wiring.hosts.get(self.name, ""), "offsets": offsets}

    def subscribed_topics(self, port: str) -> list[str]:
        for s in self.wiring.subscriptions:
            if s.port == port:
                return list(s.topics)
        return []

    def publish(self, port: str, msg: Message) -> int:
        """Publish on a port; returns the sequence number. Arrays must not change afterwards."""
        if self.publisher is None:
            raise RuntimeError("publish before the node started")
        return self.publisher.publish(self.topic(port), msg, should_stop=self._give_up_sending,
                                      join_timeout_s=self.params["join_timeout_s"],
                                      on_join_timeout=self._join_timeout)

    def next_seq(self, port: str) -> int:
        return self.publisher.topics[self.topic(port)].seq

    def publish_raw(self, port: str, frames: list) -> None:
        """Send already-encoded frames ``[header, *buffers]`` verbatim on a port (the player)."""
        topic = self.topic(port)
        self.publisher.send_frames(topic, [topic.encode(), *frames], should_stop=self._give_up_sending,
                                   join_timeout_s=self.params["join_timeout_s"], on_join_timeout=self._join_timeout)

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Timer:
        t = Timer(time.monotonic() + max(0.0, delay_s), fn, None)
        heapq.heappush(self._timers, (t.due, next(self._tick), t))
        return t

    def call_every(self, period_s: float, fn: Callable[[], None]) -> Timer:
        t = Timer(time.monotonic() + period_s, fn, period_s)
        heapq.heappush(self._timers, (t.due, next(self._tick), t))
        return t

    def stay_awake(self, until: float) -> None:
        self._awake_until = until

    def set_health(self, ok: bool, detail: str = "") -> None:
        if self._health != (ok, detail):
            self._health = (ok, detail)
            if self.control is not None:  # before setup, sent with the hello
                self._control_send(NodeHealth(name=self.name, token=self.wiring.token, ok=ok, detail=detail))

    def run_in_background(self, job, done) -> None:
        if self._jobs is None:
            self._jobs = queue.SimpleQueue()
            threading.Thread(target=self._worker, name=f"{self.name}-worker", daemon=True).start()
        self._jobs.put((job, done))

    def _worker(self) -> None:
        while True:
            job, done = self._jobs.get()
            try:
                outcome = (job(), None)
            except BaseException as exc:  # noqa: BLE001 - handed to done() in the main thread
                outcome = (None, exc)
            self._finished.put((done, *outcome))
            self._wake()

    def _run_finished(self) -> None:
        while True:
            try:
                done, result, error = self._finished.get_nowait()
            except queue.Empty:
                return
            self._call(done, result, error)

    def _settle_heap(self) -> None:
        """Collect, then freeze every object the process holds (see the module's docstring): later collections
        walk only what was made since."""
        t0 = time.perf_counter()
        self._gc.settling = True
        try:
            gc.collect()
        finally:
            self._gc.settling = False
        gc.freeze()
        self._gc.settles += 1
        self._settled_modules = len(sys.modules)
        self.log.debug("node.heap_settled", f"{gc.get_freeze_count()} objects frozen, collected in "
                       f"{(time.perf_counter() - t0) * 1e3:.1f} ms", frozen=gc.get_freeze_count())

    def stop(self, reason: str = "", code: int = 0) -> None:
        if not self._stopping:
            self._stopping = True
            self._stop_reason = reason
            self._wake()
        self._exit_code = self._exit_code or code

    @property
    def stopping(self) -> bool:
        return self._stopping

    def _give_up_sending(self) -> bool:
        return self._stopping and time.monotonic() > self._publish_grace_until

    @property
    def graph_ready(self) -> bool:
        return self._graph_ready

    # ---------------------------------------------------------- internals

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (BlockingIOError, OSError):
            pass

    def _publish_log(self, level: str, event: str, text: str, fields: dict) -> None:
        if self.publisher is None or self._in_log_publish or "log" not in self._ports:
            return
        self._in_log_publish = True
        try:
            self.publisher.publish(self.topic("log"),
                                   Log(level=level, event=event, text=text, fields=plain(fields),
                                       capture_ns=time.time_ns()),
                                   should_stop=self._give_up_sending,
                                   join_timeout_s=min(1.0, self.params["join_timeout_s"]),
                                   on_join_timeout=lambda *a: None)
        except (PublishAborted, zmq.ZMQError):
            pass
        finally:
            self._in_log_publish = False

    def _join_timeout(self, topic: str, missing: set) -> None:
        self.log.error("node.join_timeout",
                       f"subscribers never joined {topic}; publishing anyway, they will miss messages",
                       topic=topic, missing=sorted(missing))

    def _decode_error(self, label: str, exc: DecodeError) -> None:
        c = self.counters[label]  # the Stats count every one; the logger prints a few per period
        self.log.warning("node.decode_error" if exc.field != "source" else "node.foreign_message", str(exc),
                         topic=label, field=exc.field, count=c.decode_errors + c.foreign)

    def _setup(self) -> None:
        curve = KeyPair.from_dict(self.wiring.curve)
        if curve is not None:
            self.gate = Gate(self.zctx, self.wiring.admitted or {}, curve=True, watchers=self.wiring.watchers)
        elif self.wiring.admitted is not None:
            self.gate = Gate(self.zctx, self.wiring.admitted)
        if self.wiring.control:
            self.control = self.zctx.socket(zmq.DEALER)
            self.control.setsockopt(zmq.LINGER, 500)
            self.control.setsockopt(zmq.MAXMSGSIZE, 16 << 20)
            if curve is not None and self.wiring.control.startswith("tcp://"):
                curve_client(self.control, curve, self.wiring.control_key)
                # a fixed routing id: after a broken link the launcher knows the reconnected socket
                self.control.setsockopt(zmq.ROUTING_ID, f"{self.name}#{os.getpid()}".encode())
                tcp_link_settings(self.control)
            self.control.connect(self.wiring.control)
        self.publisher = Publisher(self.zctx, self.wiring.bind, source=self.name, pub_id=new_pub_id(),
                                   hwm=self.params["reliable_hwm"], counters=self.counters,
                                   gate=self.gate, curve=curve)
        for p in self.wiring.publications:
            self.publisher.add_topic(p.topic, p.schema, p.reliable_subscribers)
        for s in self.wiring.subscriptions:
            hwm = self.params["reliable_hwm"] if s.mode == "reliable" else self.params["latest_hwm"]
            self.subs.append(Subscription(self.zctx, s, subscriber=self.name, hwm=hwm, counters=self.counters,
                                          tracker=self.tracker, user=self.wiring.user, key=self.wiring.key,
                                          curve=curve, gate=self.gate))
        self._control_send(NodeHello(name=self.name, pid=os.getpid(), token=self.wiring.token,
                                     endpoints=dict(self.publisher.endpoints)))
        if self._health != (True, ""):
            self._control_send(NodeHealth(name=self.name, token=self.wiring.token, ok=self._health[0],
                                          detail=self._health[1]))

    def _control_send(self, msg: Message) -> None:
        """One control message to the launcher (``messages/control.py``), never blocking."""
        if self.control is None:
            return
        try:
            frames = encode_control(msg, source=self.name, pub_id=self._control_pub_id, seq=next(self._control_seq))
        except EncodeError as exc:  # a command result that cannot travel: say so instead
            if not isinstance(msg, CommandReply):
                raise
            frames = encode_control(CommandReply(name=msg.name, token=msg.token, id=msg.id, ok=False,
                                                 error=f"result cannot be sent: {exc}"),
                                    source=self.name, pub_id=self._control_pub_id, seq=next(self._control_seq))
        try:
            self.control.send_multipart(frames, zmq.NOBLOCK)
        except zmq.ZMQError:
            pass

    def _handle_control(self) -> None:
        for _ in range(1000):
            try:
                frames = self.control.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            try:
                msg, _ = decode_control(frames, TO_NODE)
            except DecodeError as exc:
                self.control_errors += 1
                self.log.warning("node.bad_control", f"control message refused: {exc}", count=self.control_errors)
                continue
            if isinstance(msg, GraphReady):
                if not self._graph_ready:
                    self._graph_ready = True
                    self._call(self.logic.on_graph_ready)
                    self._settle_heap()
            elif isinstance(msg, NodeCommand):
                self._run_command(msg)
            elif isinstance(msg, NodeShutdown):
                self.stop("launcher asked" + (f": {msg.reason}" if msg.reason else ""))
            elif isinstance(msg, Reconnect):
                for sub in self.subs:
                    kind = "reliable" if sub.mode == "reliable" else "lossy"
                    if msg.old.get(kind) and msg.endpoints.get(kind):
                        sub.reconnect(msg.publisher, msg.old[kind], msg.endpoints[kind])
                self.log.info("node.reconnect", f"publisher {msg.publisher} moved to {msg.endpoints}",
                              publisher=msg.publisher)
            elif isinstance(msg, Admit):
                if self.gate is not None:
                    self.gate.admit(msg.users)
            elif isinstance(msg, ClockOffsets):
                self.wiring.clocks = {h: list(v) for h, v in msg.clocks.items()}
            elif isinstance(msg, PeerRestarted):
                self._call(self.logic.on_peer_restarted, msg.node, msg.how, list(msg.subscribes))
            elif isinstance(msg, PeerGone):
                # a subscriber that never joined (or a publisher that never confirmed) would hold readiness forever
                if self.publisher is not None:
                    self.publisher.forget_subscriber(msg.node)
                for sub in self.subs:
                    sub.forget_publisher(msg.node)
                self._call(self.logic.on_peer_gone, msg.node, msg.how, list(msg.subscribes))

    def _run_command(self, cmd: NodeCommand) -> None:
        reply = dict(name=self.name, token=self.wiring.token, id=cmd.id)
        try:
            result = self.logic.on_command(cmd.name, dict(cmd.args))
            out = CommandReply(**reply, ok=True, result=plain(result))
        except CommandError as exc:
            out = CommandReply(**reply, ok=False, error=str(exc))
        except Exception as exc:  # noqa: BLE001 - a bad command must not kill the node
            self.handler_errors += 1
            self.log.error("node.handler_error", f"command {cmd.name!r} failed: {exc!r}",
                           traceback=traceback.format_exc(limit=5))
            out = CommandReply(**reply, ok=False, error=f"{type(exc).__name__}: {exc}")
        self._control_send(out)

    def _call(self, fn, *args) -> None:
        try:
            fn(*args)
        except PublishAborted:
            pass
        except Exception as exc:  # noqa: BLE001
            self.handler_errors += 1
            self.log.error("node.handler_error", f"{getattr(fn, '__qualname__', fn)} raised {exc!r}",
                           traceback=traceback.format_exc(limit=8))

    def _maybe_ready(self) -> None:
        """Ready: every wired reliable subscriber has joined this node's topics, and every wired publisher has
        confirmed this node's joins (a respawned node is announced to the others only then: what they publish
        after that reaches it). A publisher silent for ``join_timeout_s`` is named, and not waited for."""
        if self._ready_sent:
            return
        if any(self.publisher.missing_joins(t) for t in self.publisher.topics):
            return
        unconfirmed = sorted(p for s in self.subs for p in s.unconfirmed)
        if unconfirmed:
            # counted from the loop's start, not the process's: a long on_start (a camera opening) read nothing
            if time.monotonic() - self._reading_since < self.params["join_timeout_s"]:
                return
            self.log.error("node.join_unconfirmed",
                           "publishers never confirmed this node's subscriptions within "
                           f"{self.params['join_timeout_s']:g} s: {', '.join(f'{p} ({t})' for p, t in unconfirmed)}; "
                           "ready anyway, it may miss what they publish first", unconfirmed=unconfirmed)
            for s in self.subs:
                s.unconfirmed.clear()
        self._ready_sent = True
        self._control_send(NodeReady(name=self.name, token=self.wiring.token))
        if self.control is None and not self._graph_ready:
            self._graph_ready = True
            self._call(self.logic.on_graph_ready)
            self._settle_heap()

    def _publish_stats(self) -> None:
        if "stats" not in self._ports:
            return
        extra = {"handler_errors": self.handler_errors, "control_errors": self.control_errors, "pid": os.getpid(),
                 "log_counts": dict(self.log.counts), "log_suppressed": dict(self.log.suppressed)}
        if self.gate is not None:
            extra["reliable_gate"] = self.gate.counters()
        extra["gc"] = self._gc.summary()
        try:
            extra.update(self.logic.stats_extra())
        except Exception as exc:  # noqa: BLE001
            extra["stats_extra_error"] = repr(exc)
        msg = Stats(uptime_s=time.monotonic() - self.started, period_s=self.params["stats_period_s"],
                    topics=self.counters.as_dict(), extra=plain(extra), capture_ns=time.time_ns())
        self.publish("stats", msg)

    def _run_timers(self) -> None:
        now = time.monotonic()
        while self._timers and self._timers[0][0] <= now and not self._stopping:
            _, _, t = heapq.heappop(self._timers)
            if t.cancelled:
                continue
            if t.period is not None:
                t.due = max(t.due + t.period, now)
                heapq.heappush(self._timers, (t.due, next(self._tick), t))
            self._call(t.fn)

    def _install_signals(self) -> None:
        def on_signal(signum, _frame):
            if not self._stopping:
                threading.Thread(target=_hard_exit_after, args=(SHUTDOWN_GRACE_S,), daemon=True).start()
            self.stop(signal.Signals(signum).name)
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)

    def _parent_gone(self) -> bool:
        return self._launcher_pid > 0 and os.getppid() != self._launcher_pid

    def run(self) -> int:
        self._install_signals()
        if self._launcher_pid:
            _die_with_parent(self._launcher_pid)
        try:
            self._setup()
        except BindError as exc:
            self.log.error("node.bind_failed", f"cannot bind {exc.endpoint}: {exc.error}; the launcher gives "
                           f"this node a new endpoint", endpoint=exc.endpoint)
            self._control_send(BindFailed(name=self.name, token=self.wiring.token, endpoint=exc.endpoint,
                                          error=exc.error))
            self._close_after_failed_setup()
            return EXIT_BIND_FAILED
        except zmq.ZMQError as exc:
            self.log.error("node.setup_failed", f"cannot set up sockets: {exc}", bind=self.wiring.bind)
            self._close_after_failed_setup()
            return 2
        self.log.info("node.start", f"{self.spec.type} node up", pid=os.getpid(),
                      publishes=[p.topic for p in self.wiring.publications],
                      subscribes=[t for s in self.wiring.subscriptions for t in s.topics])
        self._call(self.logic.on_start)
        self._settle_heap()
        self.call_every(self.params["stats_period_s"], self._publish_stats)
        poller = zmq.Poller()
        poller.register(self._wake_r, zmq.POLLIN)
        poller.register(self.publisher.reliable, zmq.POLLIN)
        poller.register(self.publisher.lossy, zmq.POLLIN)
        if self.control is not None:
            poller.register(self.control, zmq.POLLIN)
        by_socket = {s.socket: s for s in self.subs}
        for s in self.subs:
            poller.register(s.socket, zmq.POLLIN)
        self._reading_since = time.monotonic()  # the publishers' confirmations are read from here on
        self.publisher.service_joins()
        self._maybe_ready()
        while not self._stopping:
            if self._parent_gone():
                self.stop("launcher died")
                break
            timeout_ms = 200
            while self._timers and self._timers[0][2].cancelled:
                heapq.heappop(self._timers)  # else the loop would wake, even spin, for a timer that will not run
            if self._timers:
                # poll counts whole milliseconds: wake at or before the deadline, then poll without
                # waiting for the rest of it (a timer then runs ~0.1 ms late, not up to 1 ms)
                timeout_ms = max(0, min(timeout_ms, int((self._timers[0][0] - time.monotonic()) * 1000)))
            awake = self._awake_until > time.monotonic()
            if awake:
                timeout_ms = 0
            try:
                events = dict(poller.poll(timeout_ms))
            except zmq.ZMQError as exc:
                if exc.errno == zmq.ETERM:
                    break
                raise
            if awake and not events:
                os.sched_yield()  # the core's other runnable threads (a camera's, an I/O thread) go first
            if self._wake_r in events:
                try:
                    os.read(self._wake_r, 4096)
                except BlockingIOError:
                    pass
            if (self.publisher.reliable in events or self.publisher.lossy in events
                    or self.publisher.unsent_confirmations):
                self.publisher.service_joins()
            if self.control is not None and self.control in events:
                self._handle_control()
            for sock, sub in by_socket.items():
                if sock in events and not self._stopping:
                    for msg, meta in sub.receive(self._decode_error):
                        self._call(self.logic.on_message, sub.port, msg, meta)
            self._maybe_ready()  # joins serviced, confirmations received, or the wait for them over
            self._run_finished()
            self._run_timers()
            if len(sys.modules) != self._settled_modules:  # a handler or job imported (a kernel loaded, say)
                self._settle_heap()
        return self._shutdown()

    def _close_after_failed_setup(self) -> None:
        """Close what setup opened (the gate's thread holds sockets: the context would not end otherwise)."""
        if self.control is not None:
            self.control.close(linger=500)
        if self.gate is not None:
            self.gate.close()
        self.zctx.destroy(linger=500)

    def _shutdown(self) -> int:
        self.log.info("node.stop", f"stopping: {self._stop_reason or 'done'}")
        # on_stop may still publish (a SessionEnd, a last Log): give blocked
        # sends a bounded grace, then give up on them.
        self._publish_grace_until = time.monotonic() + 0.8
        self._call(self.logic.on_stop)
        try:
            self._publish_stats()
        except (PublishAborted, zmq.ZMQError):
            pass
        self._control_send(NodeBye(name=self.name, token=self.wiring.token, reason=self._stop_reason))
        for s in self.subs:
            s.close()
        if self.publisher is not None:
            self.publisher.close(linger_ms=500)
        if self.control is not None:
            self.control.close()
        if self.gate is not None:
            self.gate.close()
        self.zctx.term()
        return self._exit_code


def _hard_exit_after(seconds: float) -> None:
    time.sleep(seconds)
    print(f"node {os.getpid()}: shutdown took over {seconds:.1f} s, exiting hard", file=sys.stderr, flush=True)
    os._exit(3)


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to send SIGTERM when the launcher dies (PR_SET_PDEATHSIG)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the getppid() check in the loop still catches it
    if os.getppid() != parent_pid:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


# -------------------------------------------------------------- entry point


def standalone_wiring(spec: NodeSpec, name: str, params: dict) -> Wiring:
    """Wiring for a node started by hand: ipc endpoints in a private run dir, nothing connected."""
    from tempfile import mkdtemp
    run_dir = mkdtemp(prefix=f"lightstage-{name}-")
    os.chmod(run_dir, 0o700)
    pubs = [PubWiring(port, resolve_topic(p.topic, "", name), p.schema)
            for port, p in spec.all_publishes().items()]
    return Wiring(name=name, type=spec.type, namespace="", params=params,
                  bind={"reliable": f"ipc://{run_dir}/{name}.r", "lossy": f"ipc://{run_dir}/{name}.l"},
                  publications=pubs, run_dir=run_dir)


def parse_param_args(items: list[str], spec: NodeSpec) -> dict:
    """``name:=value`` (YAML-typed value) pairs for standalone runs."""
    import yaml
    out = {}
    for item in items:
        name, sep, raw = item.partition(":=")
        if not sep:
            raise ParamError(f"expected name:=value, got {item!r}")
        out[name] = yaml.safe_load(raw) if raw else ""
    spec.resolve_params(out)
    return out


def main(spec: NodeSpec, logic_cls: type[NodeLogic], argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog=f"python -m nodes.{spec.type}", description=spec.help,
                                     epilog=_params_help(spec), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--wiring", help="wiring JSON written by the launcher")
    parser.add_argument("--name", default=spec.type, help="node name when started by hand")
    parser.add_argument("params", nargs="*", metavar="name:=value", help="parameters when started by hand")
    args = parser.parse_args(argv)
    try:
        if args.wiring:
            with open(args.wiring) as fh:
                wiring = Wiring.from_json(fh.read())
        else:
            wiring = standalone_wiring(spec, args.name, parse_param_args(args.params, spec))
            print(f"{args.name}: publishing on {wiring.bind}", file=sys.stderr)
        runner = NodeRunner(spec, logic_cls, wiring)
    except (ParamError, OSError, ValueError, KeyError) as exc:
        print(f"{spec.type}: {exc}", file=sys.stderr)
        sys.exit(2)
    sys.exit(runner.run())


def _params_help(spec: NodeSpec) -> str:
    lines = ["parameters:"]
    for name, p in sorted(spec.all_params().items()):
        lines.append(f"  {name} ({p.type}, default {p.default!r}): {p.help}")
    lines.append("publishes: " + ", ".join(f"{port} -> {p.topic} [{p.schema}]" for port, p in spec.all_publishes().items()))
    if spec.subscribes:
        lines.append("subscribes: " + ", ".join(f"{port} <- {s.topic} [{s.schema or 'any'}, {s.mode}]"
                                                for port, s in spec.subscribes.items()))
    return "\n".join(lines)
