"""`lightstage topic list | hz | echo | info`: look at the topics of a running graph.

``hz`` and ``echo`` subscribe in latest mode through the publishers' lossy
sockets, so watching never slows the graph down.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from lightstage.messages.wire import Message, Meta
from lightstage.tools.client import GraphClient, GraphError
from .common import add_graph_arg, fail, print_json


def register(sub) -> None:
    p = sub.add_parser("topic", help="topics of a running graph")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    lp = verbs.add_parser("list", help="topics with their types")
    lp.add_argument("--json", action="store_true", help="topics, types, publishers and endpoints as JSON")
    add_graph_arg(lp)
    lp.set_defaults(func=run_list)
    ip = verbs.add_parser("info", help="publishers, subscribers and counters of a topic")
    ip.add_argument("topic")
    ip.add_argument("--json", action="store_true")
    add_graph_arg(ip)
    ip.set_defaults(func=run_info)
    hp = verbs.add_parser("hz", help="publish rate, bandwidth and drops of a topic")
    hp.add_argument("topic")
    hp.add_argument("--window", type=int, default=100, help="messages in the rate window")
    hp.add_argument("--reports", type=int, default=0, help="stop after this many reports (0: until Ctrl-C)")
    hp.add_argument("--period", type=float, default=1.0, help="seconds between reports")
    hp.add_argument("--json", action="store_true", help="one JSON object per report")
    add_graph_arg(hp)
    hp.set_defaults(func=run_hz)
    ep = verbs.add_parser("echo", help="print messages of a topic (arrays summarised)")
    ep.add_argument("topic")
    ep.add_argument("--count", type=int, default=0, help="stop after this many messages (0: until Ctrl-C)")
    ep.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds without one")
    ep.add_argument("--json", action="store_true", help="one JSON object per message")
    add_graph_arg(ep)
    ep.set_defaults(func=run_echo)


def run_list(args) -> int:
    try:
        topics = GraphClient(args.graph).request("topics")
    except GraphError as exc:
        return fail(str(exc))
    if args.json:
        print_json([{"name": t["name"], "type": t["schema"],
                     "publishers": [{"node": p["node"], "endpoints": p["endpoints"]} for p in t["publishers"]],
                     "subscribers": t["subscribers"]} for t in topics])
        return 0
    for t in topics:
        print(f"{t['name']:32s} [{t['schema']}]  pub={len(t['publishers'])} sub={len(t['subscribers'])}")
    return 0


def run_info(args) -> int:
    try:
        info = GraphClient(args.graph).request("topic_info", topic=args.topic)
    except GraphError as exc:
        return fail(str(exc))
    if args.json:
        print_json(info)
        return 0
    print(f"topic: {info['name']}\ntype: {info['schema']}\npublishers:")
    for p in info["publishers"]:
        print(f"  {p['node']}: {p['out_msgs']} msgs, {p['out_bytes'] / 1e6:.1f} MB, waited {p['wait_s']:.2f} s "
              f"(reliable {p['endpoints']['reliable']}, lossy {p['endpoints']['lossy']})")
    print("subscribers:")
    for s in info["subscribers"]:
        print(f"  {s['node']} ({s['mode']}): {s['in_msgs']} msgs, {s['drops']} dropped, "
              f"{s['decode_errors']} decode errors, {s['superseded']} superseded")
    return 0


@dataclass
class RateWindow:
    """Rate statistics over the last ``size`` messages, kept apart from printing."""

    size: int
    stamps: list[float] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    received: int = 0
    gaps: int = 0
    _last: dict = field(default_factory=dict)
    _reported: int = 0  # messages received at the previous report

    def add(self, meta: Meta, t: float) -> None:
        self.received += 1
        key = (meta.source, meta.pub_id)
        last = self._last.get(key)
        if last is not None and meta.seq > last + 1:
            self.gaps += meta.seq - last - 1
        self._last[key] = meta.seq
        self.stamps.append(t)
        self.seqs.append(meta.seq)
        self.sizes.append(meta.nbytes)
        if len(self.stamps) > self.size:
            del self.stamps[0], self.seqs[0], self.sizes[0]

    def report(self, now: float | None = None) -> dict:
        """Statistics of the window; once a burst has ended, ``stale`` and how long ago the last one came
        (not the old average again: ros2's ``topic hz`` says "no new messages" too)."""
        n = len(self.stamps)
        out = {"received": self.received, "dropped_here": self.gaps}
        fresh = self.received > self._reported
        self._reported = self.received
        if not fresh:
            out["stale"] = True
            if n and now is not None:
                out["since_last_s"] = now - self.stamps[-1]
            return out
        if n >= 2:
            dt = self.stamps[-1] - self.stamps[0]
            intervals = np.diff(self.stamps)
            out.update(rate_hz=(n - 1) / dt if dt > 0 else float("inf"),
                       publish_rate_hz=(self.seqs[-1] - self.seqs[0]) / dt if dt > 0 else float("inf"),
                       min_s=float(intervals.min()), max_s=float(intervals.max()),
                       std_s=float(intervals.std()), bandwidth_Bps=sum(self.sizes[1:]) / dt if dt > 0 else 0.0,
                       window=n)
        return out


def run_hz(args) -> int:
    try:
        client = GraphClient(args.graph)
        reader = client.subscribe(args.topic)
    except GraphError as exc:
        return fail(str(exc))
    window = RateWindow(args.window)
    reports = 0
    next_report = time.monotonic() + args.period
    try:
        while args.reports == 0 or reports < args.reports:
            item = reader.read(max(0.01, next_report - time.monotonic()))
            if item is not None:
                window.add(item[1], time.monotonic())
            if time.monotonic() >= next_report:
                next_report += args.period
                reports += 1
                rep = window.report(time.monotonic())
                try:
                    subs = client.request("topic_info", topic=args.topic)["subscribers"]
                    rep["graph_drops"] = sum(s["drops"] for s in subs)
                except GraphError:
                    pass
                if args.json:
                    print(json.dumps(rep), flush=True)
                elif "rate_hz" in rep:
                    print(f"average rate: {rep['rate_hz']:.3f} Hz (publisher {rep['publish_rate_hz']:.3f} Hz)\n"
                          f"  min: {rep['min_s']:.4f}s max: {rep['max_s']:.4f}s std dev: {rep['std_s']:.5f}s "
                          f"window: {rep['window']}  bandwidth: {rep['bandwidth_Bps'] / 1e6:.2f} MB/s  "
                          f"dropped here: {rep['dropped_here']}  dropped in graph: {rep.get('graph_drops', '?')}",
                          flush=True)
                elif "since_last_s" in rep:
                    print(f"no new messages (the last one {rep['since_last_s']:.1f} s ago)", flush=True)
                else:
                    print("no new messages", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        reader.close()
    return 0


def summarise(msg: Message, meta: Meta) -> dict:
    """A printable dict of a message: scalars as they are, arrays as shape/dtype/range."""
    out = {"topic": meta.topic, "schema": meta.schema, "seq": meta.seq, "source": meta.source,
           "session": msg.session, "capture_ns": msg.capture_ns}
    for name, value in vars(msg).items():
        if name in ("session", "capture_ns"):
            continue
        out[name] = _summary(value)
    return out


def _summary(value):
    if isinstance(value, np.ndarray):
        finite = value[np.isfinite(value)] if value.dtype.kind == "f" else value
        rng = [float(finite.min()), float(finite.max())] if finite.size else None
        return {"array": list(value.shape), "dtype": value.dtype.str, "range": rng}
    if isinstance(value, dict):
        return {k: _summary(v) for k, v in value.items()}
    return value


def run_echo(args) -> int:
    try:
        reader = GraphClient(args.graph).subscribe(args.topic)
    except GraphError as exc:
        return fail(str(exc))
    shown = 0
    try:
        while args.count == 0 or shown < args.count:
            item = reader.read(args.timeout if args.timeout > 0 else 3600.0)
            if item is None:
                if args.timeout > 0:
                    return fail(f"no message on {args.topic} within {args.timeout} s")
                continue
            s = summarise(*item)
            print(json.dumps(s, default=str) if args.json else "---\n" + "\n".join(f"{k}: {v}" for k, v in s.items()),
                  flush=True)
            shown += 1
    except KeyboardInterrupt:
        pass
    finally:
        reader.close()
    return 0
