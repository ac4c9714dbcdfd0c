"""`lightstage launch FILE [arg:=value] [node.param:=value]`: check, wire and run a graph."""

from __future__ import annotations

import json
import sys
import threading
import time

from lightstage.tools.client import GraphClient, GraphError
from lightstage.tools.launch import LaunchError, assign_endpoints, build, load
from lightstage.tools.launch.hosts import HostsError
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
    p.add_argument("--host", metavar="NAME", help="a graph across hosts: run this host's share (default: the first "
                   "host's, whose launcher the others join)")
    p.add_argument("--join-timeout", type=float, default=600.0, metavar="S",
                   help="a graph across hosts: how long the first host waits for the others (default 600 s)")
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
            **({"hosts": {h.name: {"address": h.address, "port": h.port} for h in graph.description.hosts.values()}}
               if graph.description.hosts else {}),
            "nodes": {n: {"type": g.spec.type, "params": g.params, "publishes": g.pubs,
                          **({"host": graph.description.host_of(g.decl)} if graph.description.hosts else {}),
                          "subscribes": {p: {"topics": t, "mode": m} for p, (t, m) in g.subs.items()}}
                      for n, g in graph.nodes.items()},
            "topics": {t: {"schema": i.schema, "publishers": i.publishers, "subscribers": i.subscribers}
                       for t, i in graph.topics.items()}})
        return 0
    desc = graph.description
    if args.host and args.host not in desc.hosts:
        return fail(f"--host {args.host}: the launch file declares "
                    + (f"the hosts {', '.join(desc.hosts)}" if desc.hosts else "no hosts (it runs on this one)"))
    if desc.hosts and args.host and args.host != desc.primary:
        return run_host_share(desc, args.host)
    return run_graph(graph, args.id, join_timeout_s=args.join_timeout)


def run_host_share(desc, host: str) -> int:
    """Run one host's nodes of a graph across hosts, for the first host's launcher."""
    from lightstage.tools.launch import keys
    from lightstage.tools.launch.hosts import HostLauncher
    from lightstage.tools.launch.registry import run_base
    from lightstage.tools.launch.supervisor import say
    try:
        mine = keys.host_keys()
        primary_key = keys.allowed_keys().get(desc.primary)
        if primary_key is None:
            raise keys.KeysError(f"this host does not trust the first host {desc.primary!r} yet: `lightstage keys "
                                 f"allow {desc.primary} ITS_HOST.KEY`")
        cleanup_stale()
        return HostLauncher(desc, host, mine, primary_key, run_base(), say).run()
    except (keys.KeysError, RunDirError) as exc:
        return fail(str(exc))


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


def run_graph(graph, graph_id: str | None = None, stop_after_s: float = 0.0, join_timeout_s: float = 600.0) -> int:
    """Wire and supervise ``graph`` until it stops; an attached graph's end stops it too."""
    try:
        cleanup_stale()
        if graph.description.hosts:
            sup = _supervisor_across_hosts(graph, graph_id, join_timeout_s)
        else:
            sup = Supervisor(assign_endpoints(graph, graph_id))
    except RunDirError as exc:
        return fail(str(exc))
    except FileExistsError:
        return fail(f"a graph with id {graph_id!r} is already running")
    except HostsError as exc:
        return fail(str(exc))
    if graph.attached is not None:  # the attached graph's publishers must let our subscribers in
        # ipc: the reliable ones (PLAIN secrets; the lossy sockets are open); CURVE: every one, by public key
        users = {gn.wiring.user: gn.wiring.curve["public"] if gn.wiring.curve else gn.wiring.key
                 for gn in graph.nodes.values()
                 if any((s.mode == "reliable" or gn.wiring.curve) and set(s.publishers) & set(graph.external_publishers())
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


def _supervisor_across_hosts(graph, graph_id, join_timeout_s: float) -> Supervisor:
    """The first host's launcher: wait for the other hosts, measure their clocks, wire every node."""
    import zmq
    from lightstage.nodes.runtime.gate import Gate
    from lightstage.tools.launch import keys
    from lightstage.tools.launch.hosts import Rendezvous, check_clock_pairing
    from lightstage.tools.launch.supervisor import say
    try:
        mine, allowed = keys.host_keys(), keys.allowed_keys()
    except keys.KeysError as exc:
        raise HostsError(str(exc)) from None
    zctx = zmq.Context()
    gate = Gate(zctx, {}, curve=True, hosts=allowed)
    rendezvous = None
    try:
        rendezvous = Rendezvous(zctx, gate, graph.description, mine)
        rendezvous.wait_for_hosts(join_timeout_s, say)
        check_clock_pairing(graph, rendezvous.peers)
        return Supervisor(assign_endpoints(graph, graph_id, hosts=rendezvous.peers), zctx=zctx, gate=gate,
                          rendezvous=rendezvous)
    except BaseException as exc:
        if rendezvous is not None:
            rendezvous.close(f"the first host's launcher stopped: {exc}")
        gate.close()
        zctx.term()
        if isinstance(exc, zmq.ZMQError):
            raise HostsError(f"cannot open the hosts channel: {exc}") from None
        raise


def _watch(sup, graph, stop_after_s: float) -> None:
    from lightstage.tools.launch.registry import running_graphs
    deadline = time.monotonic() + stop_after_s if stop_after_s else None
    while not sup.stopping:
        if deadline is not None and time.monotonic() >= deadline:
            sup.request_stop(f"{stop_after_s:g} s elapsed")
        elif graph.attached is not None and graph.attached.graph_id not in {g["graph_id"] for g in running_graphs()}:
            sup.request_stop(f"the attached graph {graph.attached.graph_id} ended")
        time.sleep(0.2)
