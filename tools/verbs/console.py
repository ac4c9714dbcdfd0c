"""`lightstage console`: the operator's web console for a running graph (a console node attached to it)."""

from __future__ import annotations

from .common import add_graph_arg, fail


def register(sub) -> None:
    p = sub.add_parser("console", help="serve the operator's web console for a running graph",
                       description="Attach a console node (nodes/console) to the running graph and serve its "
                                   "page: nodes and health, rates and drops, live log, session control, live "
                                   "previews with histograms, the LED pattern, the maps of the last session. "
                                   "Ctrl-C, or the graph's end, stops it.")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback: from another "
                   "machine use an SSH tunnel, ssh -L 8080:127.0.0.1:8080 rig)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (0: any free port, logged)")
    p.add_argument("--preview-px", type=int, default=320, help="width of the live previews")
    add_graph_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from lightstage.tools.client import GraphError
    from .bag import run_one_node
    from .launch import attached_graph
    try:
        attach = attached_graph(args.graph or "-")
    except GraphError as exc:
        return fail(str(exc))
    params = {"host": args.host, "port": args.port, "preview_px": args.preview_px, "query": attach.query}
    return run_one_node("console", "console", params, attach=attach, label="<console>")
