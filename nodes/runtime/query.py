"""One request to a launcher's query socket (``messages/CONTROL.md``): what the CLI's ``GraphClient`` and the
console node both send, so there is one client of that protocol."""

from __future__ import annotations

import itertools

import zmq

from lightstage.messages.control import QUERY_TOPIC, Query, QueryReply, decode_control, encode_control, plain
from lightstage.messages.wire import DecodeError, new_pub_id


class QueryFailed(RuntimeError):
    """The launcher refused, did not answer in time, or answered something unreadable (the text says which)."""


class QueryClient:
    """Queries to the launcher at ``endpoint``, one REQ socket per request (a dead launcher leaves no state)."""

    def __init__(self, endpoint: str, source: str, zctx: zmq.Context | None = None):
        self.endpoint, self.source = endpoint, source
        self.zctx = zctx or zmq.Context.instance()
        self._pub_id, self._seq = new_pub_id(), itertools.count()

    def request(self, op: str, timeout_s: float = 5.0, **args):
        sock = self.zctx.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(self.endpoint)
        try:
            sock.send_multipart(encode_control(Query(op=op, args=plain(args)), source=self.source,
                                               pub_id=self._pub_id, seq=next(self._seq), topic=QUERY_TOPIC))
            if not sock.poll(int(timeout_s * 1000)):
                raise QueryFailed(f"launcher did not answer {op!r} within {timeout_s:.0f} s")
            try:
                reply, _ = decode_control(sock.recv_multipart(copy=False), (QueryReply,), topic=QUERY_TOPIC)
            except DecodeError as exc:
                raise QueryFailed(f"unreadable answer from the launcher: {exc}") from None
        finally:
            sock.close()
        if not reply.ok:
            raise QueryFailed(reply.error or f"{op} failed")
        return reply.result

    def command(self, node: str, name: str, args: dict | None = None, timeout_s: float = 30.0):
        """A node's command, relayed by the launcher (it waits ``timeout_s`` for the node)."""
        return self.request("command", timeout_s=timeout_s + 1.0, node=node, name=name, args=args or {},
                            node_timeout_s=timeout_s)
