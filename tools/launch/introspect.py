"""What tools may ask of a running graph: its query socket, and the logs and stats it watches.

* The **monitor** subscribes to every node's ``log`` and ``stats`` topics
  through their lossy sockets (the launcher watches, it never slows a node
  down; gaps are counted as ``log_drops``).
* The **query socket** (a ROUTER, ``messages/control.py``: ``Query`` in,
  ``QueryReply`` out) answers ``graph``, ``nodes``, ``topics``,
  ``topic_info``, ``logs``, and relays ``command`` to a node and
  ``shutdown`` to the supervisor. Each op is one method of
  :class:`Introspection`, listed in :attr:`Introspection.OPS`.
"""

from __future__ import annotations

import collections
import itertools
import os
import time

import zmq

from lightstage.messages.control import QUERY_TOPIC, Query, QueryReply, decode_control, encode_control, plain
from lightstage.messages.types import Log, Stats
from lightstage.messages.wire import DecodeError, decode, new_pub_id
from lightstage.nodes.runtime.gate import curve_client


class QueryError(Exception):
    """A query that cannot be answered (its text goes back to the tool)."""


class Introspection:
    OPS = ("graph", "nodes", "topics", "topic_info", "logs", "command", "shutdown", "admit")

    def __init__(self, supervisor):
        self.sup = supervisor
        self.graph = supervisor.graph
        self.logs: collections.deque = collections.deque(maxlen=500)
        self.log_drops = 0
        self.query_errors = 0
        self._monitor_seq: dict[tuple[str, str], tuple[int, int]] = {}
        self._pub_id = new_pub_id()
        self._seq = itertools.count()

    # ------------------------------------------------------------ sockets

    def open(self, zctx: zmq.Context) -> None:
        self.query = zctx.socket(zmq.ROUTER)
        self.query.setsockopt(zmq.LINGER, 0)
        self.query.bind(self.graph.query)
        self.monitor = zctx.socket(zmq.SUB)
        self.monitor.setsockopt(zmq.RCVHWM, 2000)
        self.monitor.setsockopt(zmq.LINGER, 0)
        for gn in self.graph.nodes.values():
            self.monitor.subscribe(gn.pubs["log"].encode())
            self.monitor.subscribe(gn.pubs["stats"].encode())
            self._watch(gn, gn.wiring.bind["lossy"])

    def _watch(self, gn, endpoint: str) -> None:
        if self.graph.launcher_keys is not None:
            curve_client(self.monitor, self.graph.launcher_keys, gn.wiring.curve["public"])
        self.monitor.connect(endpoint)

    def reconnect(self, node: str, old: dict, new: dict) -> None:
        """A node moved to new endpoints: watch its lossy socket there."""
        try:
            self.monitor.disconnect(old["lossy"])
        except zmq.ZMQError:
            pass
        self._watch(self.graph.nodes[node], new["lossy"])

    def sockets(self) -> list:
        return [self.query, self.monitor]

    def handle(self, events: dict) -> None:
        if self.query in events:
            self._handle_queries()
        if self.monitor in events:
            self._handle_monitor()

    def close(self) -> None:
        self.query.close()
        self.monitor.close()

    # ------------------------------------------------------------ monitor

    def _handle_monitor(self) -> None:
        for _ in range(1000):
            try:
                frames = self.monitor.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            try:
                msg, meta = decode(frames)
            except DecodeError:
                continue
            key = (meta.topic, meta.source)
            prev = self._monitor_seq.get(key)
            if prev is not None and prev[0] == meta.pub_id and meta.seq > prev[1] + 1:
                self.log_drops += meta.seq - prev[1] - 1
            self._monitor_seq[key] = (meta.pub_id, meta.seq)
            np_ = self.sup.procs.get(meta.source)
            if isinstance(msg, Stats) and np_ is not None:
                np_.last_stats = {"uptime_s": msg.uptime_s, "topics": msg.topics, "extra": msg.extra,
                                  "received": time.time()}
            elif isinstance(msg, Log):
                self.logs.append({"node": meta.source, "level": msg.level, "event": msg.event,
                                  "text": msg.text, "fields": msg.fields, "t_ns": msg.capture_ns})

    # ------------------------------------------------------------ queries

    def _reply(self, route: list, ok: bool, result=None, error: str = "") -> None:
        frames = encode_control(QueryReply(ok=ok, result=plain(result), error=error), source="launcher",
                                pub_id=self._pub_id, seq=next(self._seq), topic=QUERY_TOPIC)
        try:
            self.query.send_multipart([*route, *frames], zmq.NOBLOCK)
        except zmq.ZMQError:
            pass

    def _handle_queries(self) -> None:
        for _ in range(1000):
            try:
                parts = self.query.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            # ROUTER + REQ: [identity, empty delimiter, topic, header]
            try:
                delim = next(i for i, p in enumerate(parts) if len(p.buffer) == 0)
            except StopIteration:
                self.query_errors += 1
                continue  # not a REQ envelope: there is no way to answer it
            route = [bytes(p.buffer) for p in parts[:delim + 1]]
            try:
                q, _ = decode_control(parts[delim + 1:], (Query,), topic=QUERY_TOPIC)
            except DecodeError as exc:
                self.query_errors += 1
                self._reply(route, False, error=f"unreadable query: {exc}")
                continue
            if q.op not in self.OPS:
                self.query_errors += 1
                self._reply(route, False, error=f"unknown query {q.op!r} (known: {', '.join(self.OPS)})")
                continue
            try:
                result = getattr(self, f"_q_{q.op}")(q.args, lambda ok, res, err, r=route: self._reply(r, ok, res, err))
            except Exception as exc:  # noqa: BLE001 - a bad query must not stop the graph
                self.query_errors += 1
                self._reply(route, False, error=str(exc) if isinstance(exc, QueryError) else
                            f"{type(exc).__name__}: {exc}")
                continue
            if result is not _LATER:
                self._reply(route, True, result)

    def _q_graph(self, args, reply) -> dict:
        sup = self.sup
        return {"graph_id": self.graph.graph_id, "file": self.graph.description.file, "ready": sup.graph_ready,
                "pid": os.getpid(), "uptime_s": time.time() - sup.started, "log_drops": self.log_drops,
                "control_errors": sup.control_errors, "query_errors": self.query_errors,
                "nodes": len(sup.procs), "topics": len(self.graph.topics),
                **({"hosts": sup.rendezvous.links()} if sup.rendezvous is not None else {})}

    def _q_nodes(self, args, reply) -> list:
        out = []
        for name, np_ in sorted(self.sup.procs.items()):
            gn = np_.gn
            out.append({"name": name, "type": gn.spec.type, "state": np_.state, "ready": np_.ready,
                        "host": self.graph.description.host_of(gn.decl),
                        "healthy": np_.health[0], "health": np_.health[1],
                        "pid": np_.proc.pid if np_.proc else None, "restarts": np_.restarts,
                        "exit_codes": np_.exit_codes, "required": gn.decl.required,
                        "respawn": gn.decl.respawn.enabled, "publishes": sorted(gn.pubs.values()),
                        "subscribes": sorted({t for ts, _ in gn.subs.values() for t in ts}),
                        "endpoints": gn.wiring.bind, "stats": np_.last_stats, "params": gn.params,
                        "publications": dict(gn.pubs),
                        "subscriptions": {port: {"topics": ts, "mode": mode} for port, (ts, mode) in gn.subs.items()}})
        return out

    def _q_topics(self, args, reply) -> list:
        return [self._topic_info(name) for name in sorted(self.graph.topics)]

    def _q_topic_info(self, args, reply) -> dict:
        topic = args.get("topic")
        if topic not in self.graph.topics:
            raise QueryError(f"no topic {topic!r} in this graph")
        return self._topic_info(topic)

    def _topic_info(self, topic: str) -> dict:
        info = self.graph.topics[topic]
        procs = self.sup.procs
        pubs = []
        external = self.graph.external_publishers()
        for p in info.publishers:
            if p in external:  # an attached graph's: its own launcher has the counters
                pubs.append({"node": p, "endpoints": external[p][1], "out_msgs": 0, "out_bytes": 0, "wait_s": 0.0,
                             "attached": True, "key": self.graph.attached.keys.get(external[p][0], "")})
                continue
            np_ = procs[p]
            counters = ((np_.last_stats or {}).get("topics") or {}).get(topic, {})
            pubs.append({"node": p, "endpoints": np_.gn.wiring.bind, "out_msgs": counters.get("out_msgs", 0),
                         "out_bytes": counters.get("out_bytes", 0), "wait_s": counters.get("wait_s", 0.0),
                         "key": (np_.gn.wiring.curve or {}).get("public", "")})
        published = sum(p["out_msgs"] for p in pubs)
        subs = []
        for s, mode in info.subscribers:
            counters = ((procs[s].last_stats or {}).get("topics") or {}).get(topic, {})
            seen = counters.get("in_msgs", 0) + counters.get("drops", 0)
            subs.append({"node": s, "mode": mode, "in_msgs": counters.get("in_msgs", 0),
                         "drops": counters.get("drops", 0), "decode_errors": counters.get("decode_errors", 0),
                         "superseded": counters.get("superseded", 0),
                         # published but not yet seen, by the last Stats of both ends: in flight,
                         # or lost at the tail of a latest-mode stream (no later seq shows the gap)
                         "behind": max(0, published - seen)})
        # CURVE graphs: the key pair this host's tools watch with; the query socket is the user's alone
        # (its run directory is 0700), so it may hand it out
        tools = {"client_keys": self.graph.tool_keys.as_dict()} if self.graph.tool_keys else {}
        return {"name": topic, "schema": info.schema, "publishers": pubs, "subscribers": subs, **tools}

    def _q_logs(self, args, reply) -> list:
        n = args.get("last", 100)
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise QueryError(f"logs: 'last' must be an int >= 0, got {n!r}")
        return list(self.logs)[-n:] if n else []

    def _q_command(self, args, reply):
        node, name = args.get("node"), args.get("name")
        if not isinstance(node, str) or not isinstance(name, str):
            raise QueryError("command needs 'node' and 'name' (strings)")
        timeout = args.get("node_timeout_s", 30.0)
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0 < timeout < 1e7:
            raise QueryError(f"command: node_timeout_s must be a positive number, got {timeout!r}")
        cargs = args.get("args") or {}
        if not isinstance(cargs, dict):
            raise QueryError("command: 'args' must be a map")
        self.sup.relay_command(node, name, cargs, float(timeout), reply)
        return _LATER  # answered when the node replies

    def _q_admit(self, args, reply) -> dict:
        users = args.get("users")
        if not isinstance(users, dict) or not all(isinstance(k, str) and isinstance(v, str) and len(v) >= 16
                                                  for k, v in users.items()):
            raise QueryError("admit needs 'users': a map of user name -> key (16 characters or more)")
        self.sup.admit(users)
        return {"admitted": sorted(users)}

    def _q_shutdown(self, args, reply) -> dict:
        self.sup.request_stop(f"shutdown requested: {args.get('reason', '')}")
        return {"stopping": True}


_LATER = object()
