"""Publish and subscribe over ZeroMQ with counted delivery.

Every node binds two sockets:

* a **reliable** XPUB with ``XPUB_NODROP``: when any reliable subscriber's
  queue is full, the send waits (back-pressure) instead of discarding;
* a **lossy** XPUB (plain PUB semantics) for ``latest``-mode subscribers
  (previews, ``topic echo``): a slow reader loses old messages, never slows
  the graph.

Subscribers track ``(topic, source, pub_id) -> seq`` and count every gap as a
drop, so no message is lost silently, whatever the mode.

Slow joiners: a subscriber adds a marker subscription naming itself
(:func:`nodes.runtime.wiring.join_topic`). A publisher sees it arrive through
XPUB and holds its first reliable publish on a topic until every subscriber
wired at launch has joined. Late joiners (a respawned node): the publisher
answers each marker with a confirmation only that subscriber receives
(:func:`nodes.runtime.wiring.join_confirmation`), and a node says it is
ready once every publisher wired to it has confirmed, so nothing published
after its readiness is announced passes it by.

Hostile peers: only subscribers with the launcher's credentials get through
the reliable socket's handshake (``gate.py``: PLAIN on ipc; on tcp every
socket is CURVE, encrypted, and keyless peers are refused both ways); subscription messages larger
than :data:`MAX_SUBSCRIPTION_BYTES` and data frames larger than the wiring's
``max_bytes`` are refused by ZeroMQ itself; a message whose ``source`` is
not wired to publish its topic is refused and counted (``foreign``), and a
sequence jump no publisher can make (more than :data:`MAX_GAP`) is counted
as ``seq_jumps``, not as 10^19 drops.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from dataclasses import dataclass, field
from typing import Callable

import zmq

from lightstage.messages.wire import DecodeError, EncodeError, Message, Meta, decode, decode_raw, encode, frames_nbytes
from .gate import RELIABLE, WATCH, Gate, KeyPair, curve_client, curve_server
from .wiring import JOIN_PREFIX, SubWiring, join_confirmation, join_topic, parse_confirmation, parse_join

MAX_SUBSCRIPTION_BYTES = 64 << 10  # a topic name or join marker is far shorter
MAX_GAP = 1 << 32  # a larger jump in one publisher's sequence numbers is no loss but a forgery or a bug


@dataclass
class TopicCounters:
    """Cumulative counters of one topic in one node."""

    out_msgs: int = 0
    out_bytes: int = 0
    wait_s: float = 0.0  # time spent waiting on back-pressure or joins
    in_msgs: int = 0
    in_bytes: int = 0
    drops: int = 0  # sequence gaps: messages published but never received
    superseded: int = 0  # received, but skipped by a latest-mode subscription
    decode_errors: int = 0
    rewinds: int = 0  # sequence went backwards (publisher restarted or a replay looped)
    publisher_restarts: int = 0
    foreign: int = 0  # refused: the source is not wired to publish this topic
    seq_jumps: int = 0  # a sequence jump larger than MAX_GAP (not counted as drops)

    def as_dict(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


class Counters(defaultdict):
    """topic -> TopicCounters."""

    def __init__(self):
        super().__init__(TopicCounters)

    def as_dict(self) -> dict:
        return {t: c.as_dict() for t, c in sorted(self.items())}


class SeqTracker:
    """Counts gaps in the per-publisher sequence numbers of each topic."""

    def __init__(self):
        self._last: dict[tuple[str, str], tuple[int, int]] = {}

    def observe(self, meta: Meta, c: TopicCounters, midstream: bool = False) -> None:
        """``midstream``: the subscriber joined this publisher's stream late; it starts where it joined."""
        key = (meta.topic, meta.source)
        prev = self._last.get(key)
        if prev is None or prev[0] != meta.pub_id:
            if prev is not None:
                c.publisher_restarts += 1
            if not midstream or prev is not None:
                lost = meta.seq  # a stream seen first at seq 5 lost 0..4
                if lost > MAX_GAP:
                    c.seq_jumps += 1
                else:
                    c.drops += lost
        else:
            last = prev[1]
            if meta.seq > last + MAX_GAP:
                c.seq_jumps += 1
            elif meta.seq > last:
                c.drops += meta.seq - last - 1
            else:
                c.rewinds += 1
        self._last[key] = (meta.pub_id, meta.seq)


def tcp_link_settings(sock: zmq.Socket) -> None:
    """A tcp socket that outlives a broken link: ZeroMQ heartbeats notice a peer behind a dead link within
    seconds (its queue is dropped, so a reliable publisher stops waiting on it), and a connect attempt gives
    up after a second and is tried again, so the connection is made again soon after the link is back (TCP
    alone may wait for minutes, and a SYN lost to the dead link is only resent after 1, 3, 7 ... s)."""
    sock.setsockopt(zmq.HEARTBEAT_IVL, 1000)
    sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 4000)
    sock.setsockopt(zmq.HEARTBEAT_TTL, 4000)
    sock.setsockopt(zmq.CONNECT_TIMEOUT, 1000)


class PublishAborted(RuntimeError):
    """A reliable publish gave up because the node is stopping."""


@dataclass
class _Topic:
    schema: str
    expected: set[str]
    joined: set[str] = field(default_factory=set)
    gate_open: bool = False
    seq: int = 0


class Publisher:
    """The two publishing sockets of a node and the per-topic sequence counters."""

    def __init__(self, zctx: zmq.Context, bind: dict[str, str], *, source: str, pub_id: int,
                 hwm: int, counters: Counters, gate: Gate | None = None, curve: KeyPair | None = None):
        self.source = source
        self.pub_id = pub_id
        self.counters = counters
        self.topics: dict[str, _Topic] = {}
        self.lossy_prefixes: set[bytes] = set()  # what latest-mode subscribers asked for
        self.unsent_confirmations: deque[bytes] = deque()  # join markers whose confirmation could not go yet
        # ``gate``: only its admitted subscribers pass the reliable socket's handshake; None: anyone (by hand)
        self.gate = gate
        self.reliable = zctx.socket(zmq.XPUB)
        self.reliable.setsockopt(zmq.XPUB_NODROP, 1)
        self.reliable.setsockopt(zmq.XPUB_VERBOSE, 1)
        self.reliable.setsockopt(zmq.SNDHWM, hwm)
        self.reliable.setsockopt(zmq.SNDTIMEO, 50)  # wake up to check for shutdown
        self.reliable.setsockopt(zmq.MAXMSGSIZE, MAX_SUBSCRIPTION_BYTES)
        self.lossy = zctx.socket(zmq.XPUB)
        self.lossy.setsockopt(zmq.SNDHWM, max(hwm, 4))
        self.lossy.setsockopt(zmq.LINGER, 0)
        self.lossy.setsockopt(zmq.MAXMSGSIZE, MAX_SUBSCRIPTION_BYTES)
        if curve is not None:
            tcp_link_settings(self.reliable)
            tcp_link_settings(self.lossy)
            curve_server(self.reliable, curve, RELIABLE)
            curve_server(self.lossy, curve, WATCH)
            gate.watch(self.reliable, "reliable")
            gate.watch(self.lossy, "lossy")
        elif self.gate is not None:
            self.reliable.plain_server = True
            self.reliable.zap_domain = RELIABLE
        self.endpoints = {"reliable": _bind(self.reliable, bind["reliable"]),
                          "lossy": _bind(self.lossy, bind["lossy"])}

    def add_topic(self, topic: str, schema: str, expected: list[str]) -> None:
        self.topics[topic] = _Topic(schema, set(expected), gate_open=not expected)

    def service_joins(self) -> None:
        """Read pending subscription messages and confirm the joins among them (non-blocking)."""
        self._send_confirmations()
        for sock in (self.reliable, self.lossy):
            while True:
                try:
                    raw = sock.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                if sock is not self.reliable:
                    # Plain XPUB passes the first subscribe and the last
                    # unsubscribe of each prefix: enough to know whether
                    # anyone listens. Nobody is ever waited for here.
                    if raw[:1] == b"\1":
                        self.lossy_prefixes.add(raw[1:])
                    elif raw[:1] == b"\0":
                        self.lossy_prefixes.discard(raw[1:])
                    continue
                parsed = parse_join(raw)
                if parsed is None:
                    continue
                subscribed, who, topic = parsed
                t = self.topics.get(topic)
                if t is None:
                    continue
                if subscribed:
                    t.joined.add(who)
                    if t.expected <= t.joined:
                        t.gate_open = True
                    self.unsent_confirmations.append(raw[1:])
                    self._send_confirmations()
                else:
                    t.joined.discard(who)

    def _send_confirmations(self) -> None:
        while self.unsent_confirmations:
            try:
                self.reliable.send_multipart(join_confirmation(self.unsent_confirmations[0], self.source),
                                             flags=zmq.NOBLOCK)
            except zmq.Again:  # its queue is already full (it joined while we stream): sent at a later look
                return
            self.unsent_confirmations.popleft()

    def missing_joins(self, topic: str) -> set[str]:
        t = self.topics[topic]
        return set() if t.gate_open else t.expected - t.joined

    def forget_subscriber(self, name: str) -> None:
        """A wired subscriber ended for good: no topic waits for its join any more."""
        for t in self.topics.values():
            t.expected.discard(name)
            if t.expected <= t.joined:
                t.gate_open = True

    def publish(self, topic: str, msg: Message, *, should_stop: Callable[[], bool],
                join_timeout_s: float, on_join_timeout: Callable[[str, set], None]) -> int:
        """Send ``msg`` on ``topic`` to both sockets; return its sequence number.

        Blocks while wired reliable subscribers have not joined (up to
        ``join_timeout_s``) and while any reliable subscriber's queue is full.
        """
        t = self.topics.get(topic)
        if t is None:
            raise EncodeError(f"topic {topic!r} is not a publication of {self.source}")
        if type(msg).SCHEMA != t.schema:
            raise EncodeError(f"topic {topic!r} carries {t.schema}, not {type(msg).SCHEMA}")
        t0 = time.monotonic()
        self._wait_for_joins(topic, t, should_stop, join_timeout_s, on_join_timeout)
        frames = encode(topic, msg, seq=t.seq, source=self.source, pub_id=self.pub_id)
        self._send(topic, frames, t0, should_stop)
        seq = t.seq
        t.seq += 1
        return seq

    def send_frames(self, topic: str, frames: list, *, should_stop: Callable[[], bool], join_timeout_s: float,
                    on_join_timeout: Callable[[str, set], None]) -> None:
        """Republish already-encoded frames verbatim (the player's path); same join and
        back-pressure rules as :meth:`publish`, the header's seq is the original publisher's."""
        t = self.topics.get(topic)
        if t is None:
            raise EncodeError(f"topic {topic!r} is not a publication of {self.source}")
        t0 = time.monotonic()
        self._wait_for_joins(topic, t, should_stop, join_timeout_s, on_join_timeout)
        self._send(topic, frames, t0, should_stop)

    def _wait_for_joins(self, topic: str, t: "_Topic", should_stop, join_timeout_s: float, on_join_timeout) -> None:
        if t.gate_open:
            return
        deadline = time.monotonic() + join_timeout_s
        while not t.gate_open:
            self.service_joins()
            if t.gate_open:
                break
            if should_stop():
                raise PublishAborted(topic)
            if time.monotonic() > deadline:
                on_join_timeout(topic, t.expected - t.joined)
                t.gate_open = True
                break
            time.sleep(0.002)

    def _send(self, topic: str, frames: list, t0: float, should_stop: Callable[[], bool]) -> None:
        while True:
            try:
                self.reliable.send_multipart(frames, copy=False)
                break
            except zmq.Again:  # SNDTIMEO: a reliable subscriber is full; look up, then wait on
                if should_stop():
                    raise PublishAborted(topic) from None
        if self._lossy_wanted(frames[0]):
            try:
                self.lossy.send_multipart(frames, copy=False, flags=zmq.NOBLOCK)
            except zmq.Again:
                pass  # a latest-mode subscriber is full: its sequence tracker counts the gap
        c = self.counters[topic]
        c.wait_s += time.monotonic() - t0
        c.out_msgs += 1
        c.out_bytes += frames_nbytes(frames)

    def _lossy_wanted(self, topic: bytes) -> bool:
        if not self.lossy_prefixes:
            return False
        return any(topic.startswith(p) for p in self.lossy_prefixes)

    def close(self, linger_ms: int) -> None:
        self.reliable.setsockopt(zmq.LINGER, linger_ms)
        self.reliable.close()
        self.lossy.close()


class BindError(RuntimeError):
    """An endpoint that cannot be bound (another process holds it)."""

    def __init__(self, endpoint: str, error: str):
        self.endpoint, self.error = endpoint, error
        super().__init__(f"cannot bind {endpoint}: {error}")


def _bind(sock: zmq.Socket, endpoint: str) -> str:
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        sock.close(linger=0)
        raise BindError(endpoint, exc.strerror) from None
    return sock.getsockopt_string(zmq.LAST_ENDPOINT)


class Subscription:
    """One subscription port: a SUB socket connected to every publisher of its topics."""

    def __init__(self, zctx: zmq.Context, wiring: SubWiring, *, subscriber: str, hwm: int,
                 counters: Counters, tracker: SeqTracker, user: str = "", key: str = "",
                 curve: KeyPair | None = None, gate: Gate | None = None):
        self.port = wiring.port
        self.mode = wiring.mode
        self.raw = wiring.raw
        self.topics = set(wiring.topics)
        self.midstream = set(wiring.midstream)
        self.sources = {t: set(s) for t, s in wiring.sources.items()}
        self.counters = counters
        self.tracker = tracker
        self.batch = 8  # reliable: messages handled per wake-up (fewer polls; ports stay fair)
        self.socket = zctx.socket(zmq.SUB)
        self.socket.setsockopt(zmq.RCVHWM, hwm)
        self.socket.setsockopt(zmq.LINGER, 0)
        if wiring.max_bytes:
            self.socket.setsockopt(zmq.MAXMSGSIZE, wiring.max_bytes)
        self.subscriber = subscriber
        #: (source, topic) pairs whose join no publisher has confirmed yet (reliable ports)
        self.unconfirmed = ({(src, t) for t, srcs in wiring.confirms.items() for src in srcs}
                            if self.mode == "reliable" else set())
        self.curve = curve
        self.publishers = dict(wiring.publishers)
        self.server_keys = dict(wiring.server_keys)
        if curve is not None and gate is not None:
            tcp_link_settings(self.socket)
            gate.watch(self.socket, f"port {self.port}")  # a publisher that cannot prove its key is counted
        elif self.mode == "reliable" and user:  # the publishers' gates let only wired subscribers in
            self.socket.plain_username = user.encode()
            self.socket.plain_password = key.encode()
        for topic in sorted(self.topics):
            self.socket.subscribe(topic.encode())
        for endpoint, publisher in sorted({e: p for p, e in wiring.publishers.items()}.items()):
            self._connect(endpoint, endpoint_owner=publisher)
        if self.mode == "reliable":
            # after the topics: a publisher must have them before it sees (and confirms) the markers. ZeroMQ
            # gives a connection the subscriptions made so far in byte order, in which markers come last
            # (wiring.JOIN_PREFIX), and later ones in order
            for topic in sorted(self.topics):
                self.socket.subscribe(join_topic(subscriber, topic))

    def _connect(self, endpoint: str, endpoint_owner: str) -> None:
        if self.curve is not None:
            curve_client(self.socket, self.curve, self.server_keys[endpoint_owner])
        self.socket.connect(endpoint)

    def reconnect(self, publisher: str, old: str, new: str) -> None:
        """``publisher`` moved to another endpoint (it could not bind its first one)."""
        if publisher not in self.publishers:
            return  # not one of this port's
        self.publishers[publisher] = new
        try:
            self.socket.disconnect(old)
        except zmq.ZMQError:
            pass  # never connected there
        self._connect(new, endpoint_owner=publisher)

    def receive(self, on_decode_error: Callable[[str, DecodeError], None]) -> list[tuple[Message, Meta]]:
        """Messages ready for the handler: one (reliable), or of each topic and camera the newest queued
        (latest: a port of several topics, a console's, loses no topic's only message to another topic's newer
        one, and a topic several cameras share, ``maps`` or ``separated``, no camera's to another's)."""
        out: list[tuple[Message, Meta]] = []
        while True:
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            if self._confirmation(frames):
                continue
            item = self._decode(frames, on_decode_error)
            if item is not None:
                if self.mode == "latest":
                    topic, camera = item[1].topic, getattr(item[0], "camera", None)
                    for i, (msg, m) in enumerate(out):
                        if m.topic == topic and getattr(msg, "camera", None) == camera:
                            self.counters[topic].superseded += 1
                            del out[i]
                            break
                out.append(item)
            if self.mode == "reliable" and len(out) >= self.batch:
                break
        return out

    def forget_publisher(self, source: str) -> None:
        """A wired publisher ended for good: its confirmation of our joins is not waited for."""
        self.unconfirmed = {(src, t) for src, t in self.unconfirmed if src != source}

    def _confirmation(self, frames) -> bool:
        """A publisher's confirmation of our join (no message: not counted, not handled)."""
        if len(frames) != 2 or not frames[0].bytes.startswith(JOIN_PREFIX):  # a topic never does
            return False
        parsed = parse_confirmation([f.bytes for f in frames])
        if parsed is not None and parsed[0] == self.subscriber:
            self.unconfirmed.discard((parsed[2], parsed[1]))
        return True

    def _decode(self, frames, on_decode_error) -> tuple[Message, Meta] | None:
        label = self._topic_label(frames)
        if label is None:
            return None  # a topic that merely shares our prefix: not ours, not a loss
        try:
            msg, meta = (decode_raw if self.raw else decode)(frames)
        except DecodeError as exc:
            self.counters[label].decode_errors += 1
            on_decode_error(label, exc)
            return None
        c = self.counters[meta.topic]
        allowed = self.sources.get(meta.topic)
        if allowed is not None and meta.source not in allowed:
            c.foreign += 1
            on_decode_error(label, DecodeError("source", f"{meta.source!r} is not wired to publish {meta.topic} "
                                                         f"(wired: {', '.join(sorted(allowed))}); refused"))
            return None
        c.in_msgs += 1
        c.in_bytes += meta.nbytes
        self.tracker.observe(meta, c, midstream=meta.source in self.midstream)
        return msg, meta

    def _topic_label(self, frames) -> str | None:
        try:
            topic = bytes(frames[0].buffer if hasattr(frames[0], "buffer") else frames[0]).decode()
        except (UnicodeDecodeError, TypeError, IndexError):
            return f"<{self.port}>"
        if topic in self.topics:
            return topic
        if any(topic.startswith(t) for t in self.topics):
            return None
        return f"<{self.port}>"

    def close(self) -> None:
        self.socket.close()
