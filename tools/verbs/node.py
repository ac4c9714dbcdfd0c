"""`lightstage node list` and `node info NAME`: the nodes of a running graph."""

from __future__ import annotations

import json

from lightstage.tools.client import GraphClient, GraphError
from .common import add_graph_arg, fail, print_json


def register(sub) -> None:
    p = sub.add_parser("node", help="nodes of a running graph")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    lp = verbs.add_parser("list", help="list nodes with state, pid and restarts")
    lp.add_argument("--json", action="store_true", help="machine-readable output")
    add_graph_arg(lp)
    lp.set_defaults(func=run_list)
    ip = verbs.add_parser("info", help="one node: state, topics by port (publishes, subscribes and how), "
                                       "parameters, health counters")
    ip.add_argument("name", help="node name (as `node list` shows it)")
    ip.add_argument("--json", action="store_true", help="machine-readable output")
    add_graph_arg(ip)
    ip.set_defaults(func=run_info)


def run_list(args) -> int:
    try:
        nodes = GraphClient(args.graph).request("nodes")
    except GraphError as exc:
        return fail(str(exc))
    if args.json:
        print_json(nodes)
        return 0
    for n in nodes:
        flags = ",".join(f for f, on in (("required", n["required"]), ("respawn", n["respawn"])) if on)
        where = f" host={n['host']}" if n.get("host") else ""  # a graph across hosts
        print(f"{n['name']:24s} {n['type']:18s} {n['state']:8s}{where} pid={n['pid']} ready={n['ready']} "
              f"restarts={n['restarts']}" + (f" [{flags}]" if flags else "")
              + ("" if n["healthy"] else f"  NOT WORKING: {n['health']}"))
    return 0


def run_info(args) -> int:
    try:
        nodes = {n["name"]: n for n in GraphClient(args.graph).request("nodes")}
    except GraphError as exc:
        return fail(str(exc))
    n = nodes.get(args.name)
    if n is None:
        return fail(f"no node {args.name!r} in the graph (nodes: {', '.join(sorted(nodes)) or 'none'})")
    if args.json:
        print_json(n)
        return 0
    extra = (n.get("stats") or {}).get("extra") or {}
    print(f"{n['name']}  ({n['type']})")
    print(f"  state: {n['state']}  ready={n['ready']}  pid={n['pid']}  restarts={n['restarts']}"
          + (f"  exit codes {n['exit_codes']}" if n["exit_codes"] else ""))
    print(f"  health: {'ok' if n['healthy'] else 'NOT WORKING: ' + n['health']}")
    print("  publishes:")
    for port, topic in sorted(n["publications"].items()):
        print(f"    {port:16s} {topic}")
    print("  subscribes:")
    for port, sub in sorted(n["subscriptions"].items()):
        print(f"    {port:16s} {', '.join(sub['topics'])}  ({sub['mode']})")
    print("  parameters:")
    for k, v in sorted(n["params"].items()):
        print(f"    {k} = {json.dumps(v, default=str)}")
    if extra:
        print("  health (last stats):")
        for k in ("handler_errors", "control_errors", "log_counts", "log_suppressed"):
            if k in extra:
                print(f"    {k} = {json.dumps(extra[k], default=str)}")
    return 0
