"""Talk to a running graph: find it, query its launcher, subscribe to its topics.

Used by the CLI verbs (``node``, ``topic``, ``capture``), the demo and tests.
"""

from __future__ import annotations

import sys
import time
from typing import Iterator

import zmq

from lightstage.messages.wire import DecodeError, Message, Meta, decode
from lightstage.nodes.runtime.gate import KeyPair, curve_client
from lightstage.nodes.runtime.query import QueryClient, QueryFailed
from lightstage.tools.launch.registry import RunDirError, running_graphs


class GraphError(RuntimeError):
    """No graph, several graphs, or the launcher did not answer."""


def find_graph(graph_id: str | None = None, needs: str | None = None, say=None) -> dict:
    """The registry entry of the graph to talk to: ``graph_id``, else the only one that fits.

    With several graphs running, the candidates are those with a node of type ``needs`` (``capture`` needs a
    light controller: a ``bag record`` graph attached to the capture graph has none), and of a graph with the
    graphs attached to it, the graph itself (its topics are theirs). ``say`` (default: stderr) is told which
    graph was picked when there was a choice.
    """
    try:
        graphs = running_graphs()
    except RunDirError as exc:
        raise GraphError(str(exc)) from None
    if graph_id:
        for g in graphs:
            if g["graph_id"] == graph_id:
                return g
        raise GraphError(f"no running graph {graph_id!r} (running: {', '.join(g['graph_id'] for g in graphs) or 'none'})")
    if not graphs:
        raise GraphError("no running graph found (start one with `lightstage launch FILE`)")
    if len(graphs) == 1:
        return graphs[0]
    fits = [g for g in graphs if not needs or needs in g.get("node_types", [needs])]
    why = f"the one with a {needs} node" if needs else ""
    ids = {g["graph_id"] for g in fits}
    roots = [g for g in fits if g.get("attached_to") not in ids]
    if len(roots) == 1:
        attached = len(fits) - 1
        why = ", ".join(w for w in (why, f"{attached} graph(s) attached to it" if attached else "") if w)
        fits = roots
    listing = ", ".join(f"{g['graph_id']} ({g['file']})" for g in graphs)
    if not fits:
        raise GraphError(f"no running graph has a {needs} node (running: {listing})")
    if len(fits) > 1:
        raise GraphError(f"several graphs are running{f' with a {needs} node' if needs else ''}; pick one with "
                         f"--graph ID: " + ", ".join(f"{g['graph_id']} ({g['file']})" for g in fits))
    (say or _say)(f"using graph {fits[0]['graph_id']} ({fits[0]['file']}): {why}")
    return fits[0]


def _say(text: str) -> None:
    print(f"lightstage: {text}", file=sys.stderr, flush=True)


class GraphClient:
    def __init__(self, graph_id: str | None = None, info: dict | None = None, needs: str | None = None):
        self.info = info or find_graph(graph_id, needs)
        self.zctx = zmq.Context.instance()
        self._query = QueryClient(self.info["query"], "client", self.zctx)

    def request(self, op: str, timeout_s: float = 5.0, **kw):
        """One Query to the launcher (``messages/control.py``); its result, or GraphError with the reason."""
        try:
            return self._query.request(op, timeout_s=timeout_s, **kw)
        except QueryFailed as exc:
            raise GraphError(str(exc)) from None

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.request("graph")["ready"]:
                return
            time.sleep(0.05)
        raise GraphError(f"graph not ready after {timeout_s:.0f} s")

    def command(self, node: str, name: str, args: dict | None = None, timeout_s: float = 30.0):
        try:
            return self._query.command(node, name, args, timeout_s=timeout_s)
        except QueryFailed as exc:
            raise GraphError(str(exc)) from None

    def attachment(self):
        """This graph as an :class:`~tools.launch.graph.AttachedGraph`: its topics and their publishers."""
        from lightstage.tools.launch.graph import AttachedGraph
        topics = {t["name"]: {"schema": t["schema"],
                              "publishers": {p["node"]: p["endpoints"] for p in t["publishers"] if not p.get("attached")}}
                  for t in self.request("topics")}
        keys = {p["node"]: p["key"] for t in self.request("topics") for p in t["publishers"]
                if p.get("key") and not p.get("attached")}
        return AttachedGraph(self.info["graph_id"], self.info.get("run_dir", ""),
                             {t: v for t, v in topics.items() if v["publishers"]}, query=self.info["query"], keys=keys)

    def subscribe(self, topic: str, hwm: int = 100) -> "TopicReader":
        info = self.request("topic_info", topic=topic)
        return TopicReader(self.zctx, topic, [p["endpoints"]["lossy"] for p in info["publishers"]], hwm,
                           keys=KeyPair.from_dict(info.get("client_keys")),
                           server_keys=[p.get("key", "") for p in info["publishers"]])


class TopicReader:
    """A latest-mode (lossy) subscriber outside the graph; it never slows the graph."""

    def __init__(self, zctx: zmq.Context, topic: str, endpoints: list[str], hwm: int, *,
                 keys: KeyPair | None = None, server_keys: list[str] = ()):
        self.topic = topic
        self.sock = zctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.RCVHWM, hwm)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.subscribe(topic.encode())
        for e, server in zip(endpoints, list(server_keys) or [""] * len(endpoints)):
            if keys is not None and server:  # a tcp graph's publishers speak CURVE only
                curve_client(self.sock, keys, server)
            self.sock.connect(e)
        self.decode_errors = 0

    def read(self, timeout_s: float) -> tuple[Message, Meta] | None:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if not self.sock.poll(max(0, int(left * 1000))):
                return None
            frames = self.sock.recv_multipart(copy=False)
            if bytes(frames[0].buffer) != self.topic.encode():
                continue  # prefix match of another topic
            try:
                return decode(frames)
            except DecodeError:
                self.decode_errors += 1

    def __iter__(self) -> Iterator[tuple[Message, Meta]]:
        while True:
            item = self.read(3600.0)
            if item is not None:
                yield item

    def close(self) -> None:
        self.sock.close()
