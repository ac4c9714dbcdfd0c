"""`lightstage node list`: the nodes of a running graph."""

from __future__ import annotations

from lightstage.tools.client import GraphClient, GraphError
from .common import add_graph_arg, fail, print_json


def register(sub) -> None:
    p = sub.add_parser("node", help="nodes of a running graph")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    lp = verbs.add_parser("list", help="list nodes with state, pid and restarts")
    lp.add_argument("--json", action="store_true", help="machine-readable output")
    add_graph_arg(lp)
    lp.set_defaults(func=run_list)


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
        print(f"{n['name']:24s} {n['type']:18s} {n['state']:8s} pid={n['pid']} ready={n['ready']} "
              f"restarts={n['restarts']}" + (f" [{flags}]" if flags else ""))
    return 0
