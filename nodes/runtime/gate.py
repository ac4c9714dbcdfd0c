"""Who may connect to a node's sockets: a ZAP handler (ZeroMQ RFC 27) for the node's context.

A reliable subscriber makes the publisher wait when it falls behind
(``XPUB_NODROP``), so only the subscribers the launch file wired (and those
the launcher admitted later, e.g. ``bag record``) may connect to it. Two
mechanisms, one per transport:

* **ipc** (one host; the run directory is the user's alone): the reliable
  socket is a ZeroMQ PLAIN server in the ZAP domain :data:`RELIABLE`; each
  subscriber connects with the user name and secret the launcher wrote into
  its wiring. The lossy socket is open to the user's processes.
* **tcp** (loopback or other hosts): every socket is CURVE (RFC 26),
  encrypted and authenticated. Each node has its own key pair for this run
  of the graph (made by the launcher, handed over in its wiring file); the
  reliable socket admits the public keys of its wired subscribers
  (:data:`RELIABLE`), the lossy socket those and the graph's watchers, the
  launcher and its tools (:data:`WATCH`), the launcher's control socket the
  graph's nodes (:data:`CONTROL`), and a primary launcher's rendezvous socket
  the host keys of ``lightstage keys`` (:data:`HOSTS`).

A peer with an unknown key fails the handshake and is counted
(:attr:`Gate.refused`, who in ``last_refused``); a peer without any key (or
with a mechanism the socket does not speak) fails before ZAP is asked, and
is counted from the socket's monitor (``handshake_failures``, per socket),
as is a server that does not prove the key its client expects.
"""

from __future__ import annotations

import itertools
import queue
import secrets
import struct
import threading
from dataclasses import dataclass

import zmq
from zmq.utils import z85

ZAP_ENDPOINT = "inproc://zeromq.zap.01"


def monitor_event(frames: list[bytes]) -> int:
    """The event of a socket monitor's message (ZeroMQ's layout: a 16-bit event and a 32-bit value, native byte
    order, then the endpoint). Read here rather than by ``zmq.utils.monitor``, which imports asyncio: 45 ms of
    every node's start."""
    return struct.unpack_from("=H", frames[0])[0]


RELIABLE = b"lightstage-reliable"
WATCH = b"lightstage-watch"
CONTROL = b"lightstage-control"
HOSTS = b"lightstage-hosts"
HANDSHAKE_FAILED = (zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
                    | zmq.EVENT_HANDSHAKE_FAILED_AUTH)


@dataclass(frozen=True)
class KeyPair:
    """A CURVE key pair, both halves Z85 text (40 characters)."""

    public: str
    secret: str

    @classmethod
    def new(cls) -> "KeyPair":
        public, secret = zmq.curve_keypair()
        return cls(public.decode(), secret.decode())

    @classmethod
    def from_dict(cls, d: dict | None) -> "KeyPair | None":
        return cls(d["public"], d["secret"]) if d else None

    def as_dict(self) -> dict:
        return {"public": self.public, "secret": self.secret}


def curve_server(sock: zmq.Socket, keys: KeyPair, domain: bytes) -> None:
    """Make ``sock`` (before it binds) a CURVE server proving ``keys``, its peers checked in ``domain``."""
    sock.curve_server = True
    sock.curve_publickey = keys.public.encode()
    sock.curve_secretkey = keys.secret.encode()
    sock.zap_domain = domain


def curve_client(sock: zmq.Socket, keys: KeyPair, server_public: str) -> None:
    """Make the next ``connect`` of ``sock`` a CURVE client of the server whose public key is ``server_public``
    (libzmq takes the server key at connect time, so one socket can connect to several servers)."""
    sock.curve_publickey = keys.public.encode()
    sock.curve_secretkey = keys.secret.encode()
    sock.curve_serverkey = server_public.encode()


class Gate:
    """The ZAP handler thread of one process, and the counter of failed handshakes on its sockets.

    ``allowed``: who passes in domains :data:`RELIABLE` and :data:`CONTROL` (PLAIN: user -> secret;
    CURVE: name -> public key); ``watchers`` (CURVE): name -> public key of those who may also use the
    lossy socket (:data:`WATCH`); ``hosts``: name -> public key for :data:`HOSTS`.
    """

    def __init__(self, zctx: zmq.Context, allowed: dict[str, str], *, curve: bool = False,
                 watchers: dict[str, str] | None = None, hosts: dict[str, str] | None = None):
        self.curve = curve
        self.allowed = dict(allowed)
        self.watchers = dict(watchers or {})
        self.hosts = dict(hosts or {})
        self.accepted = 0
        self.refused = 0
        self.last_refused = ""
        self.handshake_failures: dict[str, int] = {}
        self._monitors: dict[zmq.Socket, str] = {}
        self._new_monitors: queue.SimpleQueue = queue.SimpleQueue()  # handed to the gate's thread
        self._monitor_ids = itertools.count()
        self._zctx = zctx
        self._lock = threading.Lock()
        self._sock = zctx.socket(zmq.REP)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.bind(ZAP_ENDPOINT)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="zap-gate", daemon=True)
        self._thread.start()

    def admit(self, users: dict[str, str]) -> None:
        with self._lock:
            self.allowed.update(users)

    def watch(self, sock: zmq.Socket, label: str) -> None:
        """Count the failed handshakes of ``sock`` (call before it binds or connects)."""
        endpoint = f"inproc://gate-monitor-{id(self):x}-{next(self._monitor_ids)}"
        sock.monitor(endpoint, HANDSHAKE_FAILED)
        pair = self._zctx.socket(zmq.PAIR)
        pair.setsockopt(zmq.LINGER, 0)
        pair.connect(endpoint)  # now, so that no event is lost before the gate's thread takes it over
        with self._lock:
            self.handshake_failures.setdefault(label, 0)
        self._new_monitors.put((pair, label))

    def _check(self, domain: bytes, mechanism: bytes, credentials: list[bytes]) -> tuple[bool, str]:
        want_mechanism = b"CURVE" if self.curve else b"PLAIN"
        if domain not in (RELIABLE, WATCH, CONTROL, HOSTS) or mechanism != want_mechanism:
            return False, f"{mechanism.decode(errors='replace')} peer in domain {domain.decode(errors='replace')!r}"
        if mechanism == b"PLAIN":
            if len(credentials) != 2:
                return False, "PLAIN peer without user and key"
            user, key = (c.decode(errors="replace") for c in credentials)
            with self._lock:
                want = self.allowed.get(user)
            if domain != RELIABLE or want is None or not secrets.compare_digest(want, key):
                return False, f"subscriber {user!r} is not wired to this node"
            return True, user
        if len(credentials) != 1 or len(credentials[0]) != 32:
            return False, "CURVE peer without a public key"
        public = z85.encode(credentials[0]).decode()
        with self._lock:
            pool = {HOSTS: self.hosts, WATCH: {**self.watchers, **self.allowed}}.get(domain, self.allowed)
            who = next((name for name, key in pool.items() if secrets.compare_digest(key, public)), None)
        if who is None:
            return False, f"unknown key {public[:8]}... in domain {domain.decode()}"
        return True, who

    def _serve(self) -> None:
        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        while not self._stop.is_set():
            while not self._new_monitors.empty():
                pair, label = self._new_monitors.get()
                self._monitors[pair] = label
                poller.register(pair, zmq.POLLIN)
            try:
                events = dict(poller.poll(50))
            except zmq.ZMQError:
                return
            for pair, label in self._monitors.items():
                if pair in events:
                    self._count_failures(pair, label)
            if self._sock not in events:
                continue
            try:
                frames = self._sock.recv_multipart()
            except zmq.ZMQError:
                return
            if len(frames) < 6:  # not a ZAP request (libzmq sends none such); REP must answer anyway
                self._sock.send_multipart([b"1.0", b"", b"400", b"bad request", b"", b""])
                continue
            version, request_id, domain, _address, _identity, mechanism, *credentials = frames
            ok, who = self._check(domain, mechanism, credentials)
            with self._lock:
                if ok:
                    self.accepted += 1
                else:
                    self.refused += 1
                    self.last_refused = who
            try:
                self._sock.send_multipart([version, request_id, b"200" if ok else b"400",
                                           b"OK" if ok else b"not admitted", who.encode() if ok else b"", b""])
            except zmq.ZMQError:
                return

    def _count_failures(self, pair: zmq.Socket, label: str) -> None:
        while True:
            try:
                frames = pair.recv_multipart(zmq.NOBLOCK)
            except (zmq.Again, zmq.ZMQError):
                return
            if monitor_event(frames) & HANDSHAKE_FAILED:
                with self._lock:
                    self.handshake_failures[label] = self.handshake_failures.get(label, 0) + 1

    def counters(self) -> dict:
        with self._lock:
            return {"accepted": self.accepted, "refused": self.refused, "last_refused": self.last_refused,
                    **({"handshake_failures": dict(self.handshake_failures)} if self.handshake_failures else {})}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close()
        for pair in self._monitors:
            pair.close()
        while not self._new_monitors.empty():
            self._new_monitors.get()[0].close()
