"""`lightstage capture`: start a session on a running graph and wait for it to finish."""

from __future__ import annotations

import json
import time

from lightstage.tools.client import GraphClient, GraphError
from lightstage.tools.progress import StageBars
from .common import add_graph_arg, fail


def register(sub) -> None:
    p = sub.add_parser("capture", help="capture a session on a running graph",
                       description="Start a capture session on the graph's light controller, wait for it to end "
                                   "and (with --maps) for every camera's maps. Prints one JSON line; exit code 1 "
                                   "if the session aborted or maps failed.")
    p.add_argument("--node", help="light controller node (default: the graph's only one)")
    p.add_argument("--session", help="session id (default: generated)")
    p.add_argument("--no-wait", action="store_true", help="return once the session has started")
    p.add_argument("--maps", action="store_true", help="also wait for the maps of every camera")
    p.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds")
    add_graph_arg(p)
    p.set_defaults(func=run)


def find_node(client: GraphClient, node_type: str, name: str | None) -> str:
    nodes = [n for n in client.request("nodes") if n["type"] == node_type]
    if name:
        if not any(n["name"] == name for n in nodes):
            raise GraphError(f"no {node_type} node named {name!r} (have: {', '.join(n['name'] for n in nodes)})")
        return name
    if len(nodes) != 1:
        raise GraphError(f"the graph has {len(nodes)} {node_type} nodes; pick one with --node")
    return nodes[0]["name"]


COMMAND_S = 30.0  # one command's deadline, within the overall timeout
POLL_COMMAND_S = 10.0  # a `result` poll's: the roughness node answers it while it computes


def capture(client: GraphClient, *, node: str | None = None, session: str | None = None, wait: bool = True,
            maps: bool = False, timeout_s: float = 300.0, poll_s: float = 0.2, setup: dict | None = None,
            progress=None) -> dict:
    """Start a session and (optionally) wait for its end and its maps. Used by the CLI, the demo and the
    calibrations (``setup``: the light controller's per-session ``pattern_set``, ``polarizations``, ``scene``).

    It asks the nodes (their ``result`` command) rather than listening to topics, so a
    message published before a listener joined cannot be missed. ``timeout_s`` bounds the whole call; each
    command gets what is left of it (at most ``COMMAND_S``). ``progress(stage, done, total)`` hears of the
    session's photographs and of the maps being made.
    """
    deadline = time.monotonic() + timeout_s

    def ask(target: str, name: str, args: dict | None = None, limit_s: float = COMMAND_S):
        left = deadline - time.monotonic()
        try:
            return client.command(target, name, args, timeout_s=max(1.0, min(limit_s, left)))
        except GraphError as exc:
            raise GraphError(f"{target} {name!r}: {exc}") from None

    lights = find_node(client, "light_controller", node)
    restarts = {n["name"]: n["restarts"] for n in client.request("nodes") if n["type"] == "roughness"}
    args = dict(setup or {})
    if session:
        args["session"] = session
    began = time.time()
    started = ask(lights, "capture", args)
    sid = started["session"]
    out = {"session": sid, "node": lights, "steps": started["steps"]}
    if not wait:
        return out
    while True:
        res = ask(lights, "result", {"session": sid})
        if progress is not None and res["status"] == "running":
            progress("steps", res.get("step", 0), max(1, started["steps"]))
        if res["status"] != "running" and res.get("rerun"):  # aborted by a restart, captured again
            out.setdefault("reruns", []).append({"session": sid, "reason": res["reason"]})
            sid = out["session"] = res["rerun"]
            restarts = {n["name"]: n["restarts"] for n in client.request("nodes") if n["type"] == "roughness"}
            continue
        if res["status"] != "running":
            break
        if time.monotonic() > deadline:
            raise GraphError(f"session {sid} did not end within {timeout_s:.0f} s")
        time.sleep(poll_s)
    out.update({k: res[k] for k in ("status", "reason", "frames_received", "frames_expected", "retries")})
    recorded = recordings(client, sid)
    if recorded:
        out["recorded"] = {r: v for r, v in recorded.items() if "error" not in v}
        failed = {r: v["error"] for r, v in recorded.items() if "error" in v}
        if failed:
            out["recording_failed"] = failed
    if maps and res["status"] == "complete":
        expected = set(started["cameras"])
        got: dict = {}
        unanswered: dict[str, str] = {}  # roughness node -> why its last `result` failed
        while set(got) < expected:
            nodes = {n["name"]: n for n in client.request("nodes") if n["type"] == "roughness"}
            for m in nodes:
                try:  # a poll: not answered soon, asked again (its host may be cut off: see link_outages)
                    answer = ask(m, "result", {"session": sid}, limit_s=POLL_COMMAND_S)
                except GraphError as exc:
                    unanswered[m] = str(exc)  # restarting: asked again below
                    continue
                unanswered.pop(m, None)
                got.update(answer["cameras"])
                for cam, pr in (answer.get("computing") or {}).items():
                    if progress is not None and cam not in got:
                        progress(f"{cam} {pr['stage']}", pr["done"], pr["total"])
            if set(got) >= expected:
                break
            cut = link_outages(client, began)
            if cut:  # a graph across hosts: what crossed a broken link during the session is gone
                for cam in expected - set(got):
                    got[cam] = {"error": f"{cut} during the session: what crossed it meanwhile is lost, so its maps "
                                         f"will not be made (capture again)"}
                break
            lost = [n for name, n in nodes.items() if n["restarts"] > restarts.get(name, 0) and n["ready"]]
            if lost:  # a new process that never saw the session: those maps will not come
                how = "; ".join(f"{n['name']} restarted (exit codes {n['exit_codes']})" for n in lost)
                for cam in expected - set(got):
                    got[cam] = {"error": f"{how} before making the maps; they are lost (reprocess the session "
                                         f"from its recording: `lightstage launch replay`)"}
                break
            if time.monotonic() > deadline:
                why = "; ".join(unanswered.values())
                raise GraphError(f"maps of {sorted(expected - set(got))} did not arrive within {timeout_s:.0f} s"
                                 + (f" ({why})" if why else ""))
            time.sleep(poll_s)
        out["maps"] = {c: r for c, r in got.items() if "error" not in r}
        failed = {c: r["error"] for c, r in got.items() if "error" in r}
        if failed:
            out["maps_failed"] = failed
    return out


def link_outages(client: GraphClient, since: float) -> str:
    """A graph across hosts: which host's link was down after ``since`` (wall clock), said for a person; ''."""
    try:
        links = client.request("graph").get("hosts") or {}
    except GraphError:
        return ""
    said = []
    for host, link in sorted(links.items()):
        for start, end in link.get("outages", []):
            if end is None or end >= since:
                how = "is down" if end is None else f"was down for {end - start:.1f} s"
                said.append(f"the link to host {host} {how} (since {time.strftime('%H:%M:%S', time.localtime(start))})")
    return "; ".join(said)


def recordings(client: GraphClient, session: str) -> dict:
    """What every recorder of the graph, or of a graph attached to it (``bag record``), holds of a session:
    ``{recorder: {"messages", "file"}}``, or ``{"error"}`` for one that failed or holds none of it."""
    from lightstage.tools.launch.registry import running_graphs
    out = {}
    graphs = [client] + [GraphClient(info=g) for g in running_graphs()
                         if g.get("attached_to") == client.info["graph_id"]]
    for g in graphs:
        try:
            nodes = [n for n in g.request("nodes") if n["type"] == "recorder"]
        except GraphError:
            continue
        for n in nodes:
            name = n["name"] if g is client else f"{n['name']}@{g.info['graph_id']}"
            try:
                st = g.command(n["name"], "status", timeout_s=10.0)
            except GraphError as exc:
                out[name] = {"error": f"did not answer: {exc}"}
                continue
            if st["error"]:
                out[name] = {"error": st["error"]}
            elif not st["sessions"].get(session):
                out[name] = {"error": "holds no message of this session"}
            else:
                out[name] = {"messages": st["sessions"][session], "file": st["file"]}
    return out


def run(args) -> int:
    try:
        client = GraphClient(args.graph, needs="light_controller")
        with StageBars("capture") as bars:
            out = capture(client, node=args.node, session=args.session, wait=not args.no_wait, maps=args.maps,
                          timeout_s=args.timeout, progress=bars)
    except GraphError as exc:
        return fail(str(exc))
    print(json.dumps(out))
    ok = out.get("status", "complete") == "complete" and not out.get("maps_failed") and not out.get("recording_failed")
    return 0 if ok else 1
