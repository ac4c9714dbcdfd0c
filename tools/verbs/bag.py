"""`lightstage bag record | info | play | recover | export | convert`: recordings (MCAP) outside a launch file.

``record`` and ``play`` run a graph of one node (recorder, player);
``record`` attaches it to a running graph and subscribes reliably to that
graph's topics, so it records without a drop what is published from the
moment it joined (the publishers wait for it when it falls behind).
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

from .common import add_graph_arg, fail, print_json


def register(sub) -> None:
    p = sub.add_parser("bag", help="recordings: record, info, play, recover, export, convert")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    rec = verbs.add_parser("record", help="record topics of a running graph (a recorder node attached to it)")
    rec.add_argument("topics", nargs="*", help="topics or globs (default: what reprocessing a capture needs)")
    rec.add_argument("-a", "--all", action="store_true", help="every topic of the graph")
    rec.add_argument("-o", "--output-dir", default="recordings", help="folder for the .mcap files")
    rec.add_argument("--name", default="", help="file stem (default: capture-<date>-<time>)")
    rec.add_argument("--duration", type=float, default=0.0,
                     help="stop after this many seconds (default: at Ctrl-C, or when the graph ends)")
    rec.add_argument("--split-mb", type=float, default=0.0, help="start a new file past this size")
    rec.add_argument("--split-s", type=float, default=0.0, help="start a new file after this long")
    rec.add_argument("--compression", choices=["lz4", "zstd", "none"], default="lz4")
    rec.add_argument("--io", choices=["direct", "buffered"], default="direct")
    add_graph_arg(rec)
    rec.set_defaults(func=run_record)
    ip = verbs.add_parser("info", help="topics, counts, duration, sessions, drops")
    ip.add_argument("file")
    ip.add_argument("--json", action="store_true")
    ip.set_defaults(func=run_info)
    pp = verbs.add_parser("play", help="republish a recording (a graph of one player node)")
    pp.add_argument("file")
    pp.add_argument("--rate", type=float, default=1.0, help="1 = recorded timing; 0 = as fast as possible")
    pp.add_argument("--loop", action="store_true")
    pp.add_argument("--topics", nargs="*", default=["*"], help="topics or globs to play")
    pp.add_argument("--remap", nargs="*", default=[], metavar="FROM:=TO")
    pp.set_defaults(func=run_play)
    rp = verbs.add_parser("recover", help="rewrite a recording cut short as a complete, indexed file")
    rp.add_argument("file")
    rp.add_argument("-o", "--out", help="output (default: FILE with .recovered.mcap)")
    rp.set_defaults(func=run_recover)
    ep = verbs.add_parser("export", help="a session's frames as linear images + manifest (for `process`)")
    ep.add_argument("file")
    ep.add_argument("--session", required=True)
    ep.add_argument("--out", required=True)
    ep.add_argument("--camera", help="camera (default: every camera of the session, one folder each)")
    ep.add_argument("--format", choices=["png", "exr"], default="png", help="16-bit PNG (integer frames) or EXR")
    ep.add_argument("--skip-damaged", action="store_true",
                    help="export what a damaged recording still holds (default: refuse, naming the damage)")
    ep.set_defaults(func=run_export)
    cp = verbs.add_parser("convert", help="a recording Foxglove and Lichtblick display (foxglove.RawImage "
                                          "frames and maps, JSON metadata and light states)")
    cp.add_argument("file")
    cp.add_argument("out", help="the new .mcap file")
    cp.add_argument("--to", choices=["foxglove"], required=True)
    cp.add_argument("--skip-damaged", action="store_true",
                    help="convert what a damaged recording still holds (default: refuse, naming the damage)")
    cp.set_defaults(func=run_convert)


def summarize(path, progress=None) -> dict:
    """What a recording holds (``bag info``); ``progress("read", messages, None)`` every 200 messages."""
    from lightstage.messages.recording import RecordingError, open_recording
    from lightstage.messages.wire import DecodeError, decode

    rec = open_recording(path)
    counts: Counter = Counter()
    sizes: Counter = Counter()
    first = last = None
    sessions: dict[str, dict] = {}
    n = 0
    bad = 0
    for m in rec.messages():
        n += 1
        try:
            m.payload()
        except RecordingError:
            bad += 1
        counts[m.topic] += 1
        sizes[m.topic] += len(m.data)
        first = m.log_time if first is None else min(first, m.log_time)
        last = m.log_time if last is None else max(last, m.log_time)
        if m.schema in ("SessionStart", "SessionEnd"):
            try:
                msg, _ = decode([m.topic.encode(), *m.payload()])
            except DecodeError:
                continue
            s = sessions.setdefault(msg.session, {})
            if m.schema == "SessionStart":
                s.update(pattern_set=msg.pattern_set, cameras=msg.cameras, layout_hash=msg.layout_hash)
            else:
                s.update(status=msg.status, frames=f"{msg.frames_received}/{msg.frames_expected}")
        if progress is not None and n % 200 == 0:
            progress("read", n, None)
    stats = rec.metadata.get("recorder_stats", {})
    drops = {}
    if "topics" in stats:
        topics = json.loads(stats["topics"])
        drops = {t: c.get("drops", 0) for t, c in topics.items()}
    return {"files": [str(f) for f in rec.files], "bytes": sum(f.stat().st_size for f in rec.files),
            "complete": rec.complete, "messages": n, "duration_s": round((last - first) / 1e9, 3) if n else 0.0,
            "topics": {t: {"schema": rec.channels.get(t, ""), "messages": counts[t], "bytes": sizes[t]}
                       for t in sorted(counts)},
            "sessions": sessions, "drops": drops, "drops_total": sum(drops.values()),
            "recorder": {k: v for k, v in stats.items() if k != "topics"},
            "metadata": sorted(rec.metadata), "attachments": sorted(rec.attachments),
            "damage": rec.damage, "bad_messages": bad}


def run_info(args) -> int:
    from lightstage.messages.recording import RecordingError
    from lightstage.tools.progress import StageBars
    try:
        with StageBars("bag info", unit="msg") as bars:
            info = summarize(args.file, progress=bars)
    except RecordingError as exc:
        return fail(str(exc))
    damaged = bool(info["damage"] or info["bad_messages"])
    if args.json:
        print_json(info)
        return 1 if damaged else 0
    print(f"files:     {', '.join(info['files'])} ({info['bytes'] / 1e6:.1f} MB)"
          + ("" if info["complete"] else "  [no index: recorder killed? try `lightstage bag recover`]"))
    print(f"messages:  {info['messages']} over {info['duration_s']} s")
    print("topics:")
    for t, c in info["topics"].items():
        print(f"  {t:28s} [{c['schema']}] {c['messages']} msgs, {c['bytes'] / 1e6:.1f} MB")
    print("sessions:")
    for sid, s in info["sessions"].items():
        print(f"  {sid}: {s.get('pattern_set', '?')} cameras={s.get('cameras', '?')} "
              f"{s.get('status', 'no end')} {s.get('frames', '')}")
    print(f"drops:     {info['drops_total']}" + (f" {info['drops']}" if info["drops_total"] else ""))
    print(f"stored:    metadata {', '.join(info['metadata'])}; attachments {', '.join(info['attachments']) or '-'}")
    if damaged:
        print(f"DAMAGED:   {len(info['damage'])} damaged part(s) skipped, {info['bad_messages']} unreadable "
              f"message(s); `lightstage bag recover` keeps the rest:")
        for line in info["damage"]:
            print(f"  {line}")
        return 1
    return 0


def run_one_node(verb: str, type_: str, params: dict, attach=None, stop_after_s: float = 0.0,
                 label: str = "") -> int:
    """Run a graph of one ``type_`` node (``bag record``, ``bag play``, ``console``) until it ends."""
    from lightstage.tools.launch import LaunchError, build
    from lightstage.tools.launch.parse import LaunchDescription, NodeDecl, Respawn
    from .launch import run_graph

    label = label or f"<bag {verb}>"
    node = NodeDecl(name=type_, type=type_, namespace="", params=params, remap={}, delivery={}, respawn=Respawn(),
                    required=True, file=label, line=0)
    try:
        graph = build(LaunchDescription(file=label, args={}, nodes=[node]), attach=attach)
    except LaunchError as exc:
        for p in exc.problems:
            print(f"error: {p}", file=sys.stderr)
        return 2
    return run_graph(graph, stop_after_s=stop_after_s)


def run_record(args) -> int:
    from lightstage.tools.client import GraphError
    from .launch import attached_graph
    try:
        attach = attached_graph(args.graph or "-")
    except GraphError as exc:
        return fail(str(exc))
    params = {"output_dir": str(Path(args.output_dir).resolve()), "name": args.name, "compression": args.compression,
              "io": args.io, "split_mb": args.split_mb, "split_s": args.split_s}
    if args.all or args.topics:
        params["topics"] = sorted(attach.topics) if args.all else args.topics
    return run_one_node("record", "recorder", params, attach=attach, stop_after_s=args.duration)


def run_play(args) -> int:
    remap = {}
    for item in args.remap:
        a, sep, b = item.partition(":=")
        if not sep:
            return fail(f"--remap expects FROM:=TO, got {item!r}")
        remap[a] = b
    return run_one_node("play", "player", {
        "file": str(Path(args.file).resolve()), "rate": args.rate, "loop": args.loop, "topics": args.topics,
        "remap": remap, "exit_when_done": not args.loop, "linger_s": 1.0})


def run_recover(args) -> int:
    from lightstage.messages.recording import recover
    src = Path(args.file)
    if not src.exists():
        return fail(f"{src}: no such file")
    dst = Path(args.out) if args.out else src.with_name(src.name.removesuffix(".mcap") + ".recovered.mcap")
    t0 = time.monotonic()
    counts = recover(src, dst)
    print(json.dumps({"source": str(src), "output": str(dst), **counts, "seconds": round(time.monotonic() - t0, 2)}))
    return 0


def run_export(args) -> int:
    from lightstage.messages.recording import RecordingError
    from lightstage.tools.capture_folder import export_session
    from lightstage.tools.progress import StageBars
    try:
        with StageBars("bag", unit="msg") as bars:
            written = export_session(args.file, args.session, Path(args.out), camera=args.camera, fmt=args.format,
                                     progress=bars, skip_damaged=args.skip_damaged)
    except (RecordingError, ValueError) as exc:
        return fail(str(exc))
    print(json.dumps({"session": args.session, "folders": [str(w) for w in written]}))
    return 0


def run_convert(args) -> int:
    from lightstage.messages.recording import RecordingError
    from lightstage.tools.foxglove import convert_to_foxglove
    from lightstage.tools.progress import StageBars
    try:
        with StageBars("bag", unit="msg") as bars:
            out = convert_to_foxglove(args.file, Path(args.out), progress=bars, skip_damaged=args.skip_damaged)
    except (RecordingError, ValueError, OSError) as exc:
        return fail(str(exc))
    print(json.dumps(out))
    return 0
