from lightstage.nodes.runtime.spec import NodeSpec, Param, Pub

SPEC = NodeSpec(
    type="synthetic_source",
    help="Publishes synthetic Frame messages (tests and benchmarks of the runtime).",
    params={
        "width": Param("int", 64, "image width", minimum=1),
        "height": Param("int", 48, "image height", minimum=1),
        "channels": Param("int", 1, "1 (mono) or 3 (RGB)", choices=(1, 3)),
        "dtype": Param("str", "u2", "pixel type", choices=("u1", "u2", "f4")),
        "count": Param("int", 10, "messages to publish (0: until stopped)", minimum=0),
        "rate_hz": Param("float", 0.0, "publish rate (0: as fast as subscribers take them)", minimum=0.0),
        "exit_when_done": Param("bool", False, "exit after the last message"),
        "start_delay_s": Param("float", 0.0, "wait after the graph is ready before publishing", minimum=0.0),
        "content": Param("str", "pattern", "pattern: (row * 7 + col) mod 251 (checkable); noise: a shaded "
                         "gradient with sensor-like noise (compresses like real photographs)",
                         choices=("pattern", "noise")),
    },
    publishes={"frames": Pub("frames", "Frame", "synthetic frames")},
    frame_bytes=lambda p, _r: {"frames": p["width"] * p["height"] * p["channels"] * {"u1": 1, "u2": 2, "f4": 4}[
        p["dtype"]]},
)
