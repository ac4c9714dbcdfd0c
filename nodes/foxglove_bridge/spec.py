from lightstage.nodes.runtime.spec import NodeSpec, Param, Sub

SPEC = NodeSpec(
    type="foxglove_bridge",
    help="Serves the graph's topics to Foxglove / Lichtblick over the Foxglove WebSocket protocol.",
    params={
        "topics": Param("list", ["*"], "topics or globs to serve (default: every topic)"),
        "host": Param("str", "127.0.0.1", "address to listen on (loopback: reach it through an SSH tunnel)"),
        "port": Param("int", 8765, "TCP port of the WebSocket server (0: any free port, logged)", minimum=0,
                      maximum=65535),
    },
    subscribes={"topics": Sub([], None, "latest", optional=True, topics_param="topics",
                              help="everything to serve, newest first")},
)
