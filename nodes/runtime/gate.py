"""Who may subscribe to a node's reliable socket: a ZAP handler (ZeroMQ RFC 27) for the node's context.

A reliable subscriber makes the publisher wait when it falls behind
(``XPUB_NODROP``), so only the subscribers the launch file wired (and those
the launcher admitted later, e.g. ``bag record``) may connect to it. The
reliable socket is a ZeroMQ PLAIN server in the ZAP domain
:data:`DOMAIN`; each subscriber connects with the user name and secret
key the launcher wrote into its wiring. Any other peer fails the handshake
and is counted (:attr:`Gate.refused`); it can still watch through the
publisher's lossy socket, which makes no one wait.

Requests of other mechanisms or domains (there are none in a graph) are
refused too.
"""

from __future__ import annotations

import secrets
import threading

import zmq

ZAP_ENDPOINT = "inproc://zeromq.zap.01"
DOMAIN = b"lightstage-reliable"


class Gate:
    """The ZAP handler thread of one node process."""

    def __init__(self, zctx: zmq.Context, allowed: dict[str, str]):
        self.allowed = dict(allowed)  # user name -> secret
        self.accepted = 0
        self.refused = 0
        self.last_refused = ""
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

    def _check(self, domain: bytes, mechanism: bytes, credentials: list[bytes]) -> tuple[bool, str]:
        if domain != DOMAIN or mechanism != b"PLAIN" or len(credentials) != 2:
            return False, f"{mechanism.decode(errors='replace')} peer in domain {domain.decode(errors='replace')!r}"
        user, key = (c.decode(errors="replace") for c in credentials)
        with self._lock:
            want = self.allowed.get(user)
        if want is None or not secrets.compare_digest(want, key):
            return False, f"subscriber {user!r} is not wired to this node"
        return True, user

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                if not self._sock.poll(50):
                    continue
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
                                           b"OK" if ok else b"not wired", who.encode() if ok else b"", b""])
            except zmq.ZMQError:
                return

    def counters(self) -> dict:
        with self._lock:
            return {"accepted": self.accepted, "refused": self.refused, "last_refused": self.last_refused}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close()
