"""`lightstage launch FILE [arg:=value] [node.param:=value]`: check, wire and run a graph."""

from __future__ import annotations

import json
import sys
import threading
import time

from lightstage.tools.client import GraphClient, GraphError
from lightstage.tools.launch import LaunchError, assign_endpoints, build, load
from lightstage.tools.launch.registry import RunDirError, cleanup_stale
from lightstage.tools.launch.supervisor import Supervisor
from .common import fail, print_json, resolve_launch_file


def register(sub) -> None:
    p = sub.add_parser("launch", help="run a launch file",
                       description="Run a YAML launch file. Overrides: ARG:=VALUE sets a declared argument, "
                                   "NODE.PARAM:=VALUE a node parameter.")
    p.add_argument("file", help="launch file (path, or a name in the project's launch/ folder)")
    p.add_argument("overrides", nargs="*", metavar="name:=value")
    p.add_argument("--check", action="store_true", help="check and print the graph, start nothing")
    p.add_argument("--show-args", action="store_true", help="print the arguments the launch file declares "
                   "(name, type, default, help), start nothing")
    p.add_argument("--id", help="graph id (default: random); tools find the graph by it")
    p.add_argument("--attach", metavar="GRAPH", help="subscribe to the topics of this running graph too (its id; "
                   "'-' for the only one running)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.show_args:
        return show_args(resolve_launch_file(args.file))
    try:
        attach = attached_graph(args.attach) if args.attach else None
    except GraphError as exc:
        return fail(str(exc))
    try:
        graph = build(load(resolve_launch_file(args.file), args.overrides), attach=attach)
    except LaunchError as exc:
        for problem in exc.problems:
            print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.check:
        print_json({
            "nodes": {n: {"type": g.spec.type, "params": g.params, "publishes": g.pubs,
                          "subscribes": {p: {"topics": t, "mode": m} for p, (t, m) in g.subs.items()}}
                      for n, g in graph.nodes.items()},
            "topics": {t: {"schema": i.schema, "publishers": i.publishers, "subscribers": i.subscribers}
                       for t, i in graph.topics.items()}})
        return 0
    return run_graph(graph, args.id)


def show_args(path) -> int:
    """``ros2 launch --show-args``: each argument, its type, its default (or that it is required), its help."""
    from lightstage.tools.launch.parse import declared_args
    try:
        declared = declared_args(path)
    except LaunchError as exc:
        for problem in exc.problems:
            print(f"error: {problem}", file=sys.stderr)
        return 2
    if not declared:
        print(f"{path.name} declares no arguments")
    for a in declared:
        default = f"default: {json.dumps(a['default'])}" if "default" in a else "required"
        choices = f", one of {', '.join(map(str, a['choices']))}" if "choices" in a else ""
        print(f"{a['name']}:={a['type']}  ({default}{choices})\n    {a['help']}".rstrip())
    return 0


def attached_graph(graph_id: str):
    """The running graph ``graph_id`` ('-': the only one) to attach to."""
    return GraphClient(None if graph_id == "-" else graph_id).attachment()


def run_graph(graph, graph_id: str | None = None, stop_after_s: float = 0.0) -> int:
    """Wire and supervise ``graph`` until it stops; an attached graph's end stops it too."""
    try:
        cleanup_stale()
        sup = Supervisor(assign_endpoints(graph, graph_id))
    except RunDirError as exc:
        return fail(str(exc))
    except FileExistsError:
        return fail(f"a graph with id {graph_id!r} is already running")
    if graph.attached is not None:  # the attached graph's publishers must let our reliable subscribers in
        users = {gn.wiring.user: gn.wiring.key for gn in graph.nodes.values()
                 if any(s.mode == "reliable" and set(s.publishers) & set(graph.external_publishers())
                        for s in gn.wiring.subscriptions)}
        try:
            GraphClient(info={"query": graph.attached.query}).request("admit", users=users)
        except GraphError as exc:
            sup.request_stop(f"attach failed: {exc}")
            sup._shutdown()
            return fail(f"the graph {graph.attached.graph_id} would not admit this one's subscribers: {exc}")
    try:
        sup.start()
    except Exception as exc:  # noqa: BLE001
        sup.request_stop(f"start failed: {exc}")
        sup._shutdown()
        return fail(f"could not start the graph: {exc}")
    if graph.attached is not None or stop_after_s:
        threading.Thread(target=_watch, args=(sup, graph, stop_after_s), daemon=True).start()
    return sup.run()


def _watch(sup, graph, stop_after_s: float) -> None:
    from lightstage.tools.launch.registry import running_graphs
    deadline = time.monotonic() + stop_after_s if stop_after_s else None
    while not sup.stopping:
        if deadline is not None and time.monotonic() >= deadline:
            sup.request_stop(f"{stop_after_s:g} s elapsed")
        elif graph.attached is not None and graph.attached.graph_id not in {g["graph_id"] for g in running_graphs()}:
            sup.request_stop(f"the attached graph {graph.attached.graph_id} ended")
        time.sleep(0.2)
