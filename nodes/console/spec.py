from lightstage.nodes.runtime.spec import NodeSpec, Param, Sub

SPEC = NodeSpec(
    type="console",
    help="Serves the operator's web console: graph status, session control, live previews, maps.",
    params={
        "host": Param("str", "127.0.0.1", "address to serve on (loopback: reach it through an SSH tunnel)"),
        "port": Param("int", 8080, "TCP port of the web page (0: any free port, logged)", minimum=0,
                      maximum=65535),
        "query": Param("str", "", "the launcher's query endpoint, for node status and session commands "
                       "(`lightstage console` sets it; empty: view only)"),
        "topics": Param("list", ["*/frames", "separated", "lights/session", "lights/state", "lights/end", "maps",
                                 "*/log", "*/stats"], "topics or globs to show"),
        "validation_pattern": Param("str", "last", "the pattern whose photograph the maps are rendered beside: "
                                    "a pattern of the session, `last` (its last one: nothing of that camera "
                                    "follows it in the session, so latest-mode delivery keeps it unless the "
                                    "console falls behind; then the session's newest that came, said so) or `off`"),
        "preview_px": Param("int", 320, "width of the live previews (pixels)", minimum=32, maximum=2048),
        "update_hz": Param("float", 4.0, "updates per second sent to each page", minimum=0.2, maximum=30.0),
    },
    subscribes={"topics": Sub([], None, "latest", optional=True, topics_param="topics",
                              help="what the console shows, newest first")},
)
