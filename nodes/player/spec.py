from fnmatch import fnmatchcase

from lightstage.nodes.runtime.spec import NodeSpec, Param, Pub


def _selected(topic: str, params: dict) -> bool:
    return any(fnmatchcase(topic, t) for t in params["topics"])


def end_topic(channels: dict[str, str], params: dict) -> str | None:
    """The port (= published topic) the player ends unended sessions on: the recording's SessionEnd topic,
    or, if it has none, the sibling ``<prefix>/end`` of its SessionStart topic (None without either)."""
    ends = sorted(t for t, s in channels.items() if s == "SessionEnd" and _selected(t, params))
    if ends:
        return params["remap"].get(ends[0], ends[0])
    starts = sorted(t for t, s in channels.items() if s == "SessionStart" and _selected(t, params))
    if not starts:
        return None
    start = params["remap"].get(starts[0], starts[0])
    return start.rpartition("/")[0] + "/end" if "/" in start else "end"


def recorded_publications(params: dict) -> dict:
    """The topics the player will publish, read from the recording (port = published topic)."""
    from lightstage.messages.recording import RecordingError, open_recording
    if not params.get("file"):
        raise ValueError("the player needs a recording: set its 'file' parameter")
    try:
        rec = open_recording(params["file"])
    except RecordingError as exc:
        raise ValueError(str(exc)) from None
    out = {}
    for topic, schema in sorted(rec.channels.items()):
        if not _selected(topic, params):
            continue
        target = params["remap"].get(topic, topic)
        out[target] = Pub("/" + target, schema or "Log", f"recorded {topic}")
    end = end_topic(rec.channels, params)
    if end is not None and end not in out:
        out[end] = Pub("/" + end, "SessionEnd", "ends of sessions the recording never ended")
    return out


SPEC = NodeSpec(
    type="player",
    help="Republishes a recording's messages verbatim (replay through the live graph).",
    params={
        "file": Param("str", "", "recording: a .mcap file, a glob, or the first file of a split set"),
        "rate": Param("float", 0.0, "1 = recorded timing, 2 = twice as fast; 0 = as fast as subscribers take them",
                      minimum=0.0),
        "topics": Param("list", ["lights/session", "lights/state", "lights/end", "*/frames", "*/notices"],
                        "recorded topics (or globs) to publish"),
        "remap": Param("dict", {}, "recorded topic -> topic to publish it on"),
        "loop": Param("bool", False, "start again at the end"),
        "start_delay_s": Param("float", 0.2, "wait after the graph is ready", minimum=0.0),
        "exit_when_done": Param("bool", False, "stop the node after the last message (and linger_s)"),
        "linger_s": Param("float", 10.0, "with exit_when_done: stay up this long after the last message, so "
                          "downstream nodes finish", minimum=0.0),
    },
    publishes_from_params=recorded_publications,
    republishes=True,  # verbatim messages of any source and size
)
