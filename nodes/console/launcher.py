"""The console's line to the launcher: one Query at a time on a REQ socket (``messages/control.py``)."""

from __future__ import annotations

import itertools

import zmq

from lightstage.messages.control import QUERY_TOPIC, Query, QueryReply, decode_control, encode_control, plain
from lightstage.messages.wire import DecodeError, new_pub_id


class LauncherError(RuntimeError):
    """The launcher refused, did not answer, or is not known (``query`` empty)."""


class Launcher:
    def __init__(self, endpoint: str, source: str):
        self.endpoint, self.source = endpoint, source
        self.zctx = zmq.Context.instance()
        self._pub_id, self._seq = new_pub_id(), itertools.count()

    def request(self, op: str, timeout_s: float = 5.0, **args):
        if not self.endpoint:
            raise LauncherError("no launcher query endpoint (start the console with `lightstage console`)")
        sock = self.zctx.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(self.endpoint)
        try:
            sock.send_multipart(encode_control(Query(op=op, args=plain(args)), source=self.source,
                                               pub_id=self._pub_id, seq=next(self._seq), topic=QUERY_TOPIC))
            if not sock.poll(int(timeout_s * 1000)):
                raise LauncherError(f"the launcher did not answer {op!r} within {timeout_s:.0f} s")
            try:
                reply, _ = decode_control(sock.recv_multipart(copy=False), (QueryReply,), topic=QUERY_TOPIC)
            except DecodeError as exc:
                raise LauncherError(f"unreadable answer from the launcher: {exc}") from None
        finally:
            sock.close()
        if not reply.ok:
            raise LauncherError(reply.error or f"{op} failed")
        return reply.result

    def command(self, node: str, name: str, args: dict | None = None, timeout_s: float = 10.0):
        return self.request("command", timeout_s=timeout_s + 1, node=node, name=name, args=args or {},
                            node_timeout_s=timeout_s)
