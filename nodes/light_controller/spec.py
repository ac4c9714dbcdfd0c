from lightstage.nodes.runtime.spec import NodeSpec, Param, Pub, Sub

SPEC = NodeSpec(
    type="light_controller",
    help="Drives the LED sphere through the gradient patterns of a capture session.",
    params={
        "backend": Param("str", "sim", "light hardware", choices=("sim", "serial", "dmx")),
        "layout": Param("str", "even", "LED layout: even[:N], latlong[:RxP], fibonacci[:N] or a .csv/.json file"),
        "rig": Param("str", "", "rig file (lightstage calibrate): its measured layout replaces `layout`, its "
                     "polarizer leaks and identity go into every SessionStart"),
        "pattern_set": Param("str", "isotropic", "patterns of a session (the capture command may ask for another: "
                             "full, olat and full+olat are the calibration sequences)",
                             choices=("isotropic", "anisotropic", "isotropic+complements", "anisotropic+complements",
                                      "full", "olat", "full+olat")),
        "bit_depth": Param("int", 16, "LED drive resolution", choices=(8, 16)),
        "polarizations": Param("list", ["cross", "parallel"], "polarization states, in capture order"),
        "polarization_mode": Param("str", "banks", "how polarization is switched", choices=("banks", "rotator")),
        "rotator_port": Param("str", "", "serial port of the polarizer rotator (polarization_mode: rotator)"),
        "rotator_angles": Param("dict", {"cross": 90.0, "parallel": 0.0}, "rotator angle (deg) per state"),
        "cameras": Param("list", ["cam0"], "cameras that must deliver a frame for every step"),
        "settle_s": Param("float", 0.0, "how long the LEDs take to show a latched state: the cameras expose from "
                          "this long after the latch (the state is announced at the latch)", minimum=0.0),
        "spin_s": Param("float", 0.001, "poll without sleeping from this long before a step's notices are due (as "
                        "long after its latch as the previous step's last one came) to this long after: they are read "
                        "as they arrive, not once the node's thread is woken (~0.1 ms later); 0: sleep", minimum=0.0),
        "frame_timeout_s": Param("float", 20.0, "wait this long for every camera's frame, then retry once",
                                 minimum=0.01),
        "ready_timeout_s": Param("float", 120.0, "wait this long for every camera to be ready for a session before "
                                 "lighting step 0, then abort (0: do not wait, for cameras that do not answer)",
                                 minimum=0.0),
        "reruns": Param("int", 1, "capture a session again (new id, ID.r1) when a node holding its state (separator, "
                        "roughness, recorder, a camera) was restarted mid-session; 0: only abort it", minimum=0),
        "auto_start": Param("bool", False, "start a session as soon as the graph is ready"),
        "auto_sessions": Param("int", 1, "sessions to run when auto_start is set", minimum=1),
        "scene": Param("dict", {"name": "orange"}, "simulated scene, sent to the cameras in SessionStart"),
        "calibration": Param("dict", {}, "rig calibration carried in SessionStart (e.g. polarizer leaks)"),
        "serial_port": Param("str", "", "LED driver serial port (backend: serial)"),
        "baudrate": Param("int", 1_000_000, "serial baud rate", minimum=1200),
        "ack_timeout_s": Param("float", 0.25, "wait this long for an ACK before resending", minimum=0.001),
        "retries": Param("int", 2, "resends of an unacknowledged frame", minimum=0),
        "watchdog_ms": Param("int", 2000, "driver turns the LEDs off after this long without a frame",
                             minimum=100, maximum=65535),
        "keepalive_s": Param("float", 0.5, "PING period while the lights are on", minimum=0.05),
        "dmx_ports": Param("list", [], "Enttec DMX USB Pro ports, one per universe (backend: dmx)"),
        "dmx_bits": Param("int", 16, "DMX channel depth: 8 (one channel) or 16 (coarse + fine)", choices=(8, 16)),
    },
    publishes={
        "session": Pub("/lights/session", "SessionStart", "a session begins"),
        "state": Pub("/lights/state", "LightState", "the LEDs show a pattern"),
        "end": Pub("/lights/end", "SessionEnd", "a session completed or aborted"),
    },
    subscribes={"notices": Sub("/*/notices", "FrameNotice", "reliable", help="cameras' frame receipts")},
)
