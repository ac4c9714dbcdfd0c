from lightstage.nodes.runtime.spec import NodeSpec, Param, Sub

SPEC = NodeSpec(
    type="counting_sink",
    help="Counts received Frame messages (tests and benchmarks of the runtime).",
    params={
        "slow_s": Param("float", 0.0, "sleep this long per message (simulates a slow consumer)", minimum=0.0),
        "crash_after": Param("int", 0, "exit with code 3 after this many messages (0: never)", minimum=0),
        "exit_after": Param("int", 0, "exit normally after this many messages (0: never)", minimum=0),
        "summary_path": Param("str", "", "write a JSON summary here on exit"),
        "verify": Param("bool", True, "check image content against the synthetic pattern"),
    },
    subscribes={"frames": Sub("frames", "Frame", "reliable")},
)
