from lightstage.nodes.runtime.spec import UNKNOWN_FRAME_BYTES, NodeSpec, Param, Pub, Sub

SPEC = NodeSpec(
    type="separator",
    help="Pairs cross and parallel frames per (session, camera, pattern) into specular and diffuse.",
    params={
        "exposure_rtol": Param("float", 1e-6, "relative exposure difference tolerated within a pair", minimum=0.0),
        "max_pending": Param("int", 64, "unpaired frames kept per session before the oldest are dropped (counted)",
                             minimum=2),
        "end_grace_s": Param("float", 30.0, "after SessionEnd, wait up to this long after the last frame received "
                             "for frames the session delivered that are still on their way (all in: 1 s), then "
                             "report what is unpaired or never arrived",
                             minimum=0.0),
        "hold_max_mb": Param("float", 2048.0, "at most this much of frames waiting for their SessionStart (the "
                             "oldest beyond it are reported and dropped)", minimum=1.0),
        "start_wait_s": Param("float", 10.0, "hold frames of a session whose SessionStart has not arrived yet (it "
                              "travels another way) this long, then report them", minimum=0.0),
    },
    publishes={"separated": Pub("/separated", "SeparatedFrame", "specular and diffuse per pattern")},
    subscribes={
        "frames": Sub("/*/frames", "Frame", help="every camera's frames"),
        "session": Sub("/lights/session", "SessionStart"),
        "end": Sub("/lights/end", "SessionEnd", optional=True),
    },
    # float32 planes of what came in as 8-bit at worst: 4x the largest frame received
    frame_bytes=lambda params, received: {"separated": 4 * received if received else UNKNOWN_FRAME_BYTES},
)
