from nodes.runtime.spec import UNKNOWN_FRAME_BYTES, NodeSpec, Param, Pub, Sub


def frame_bytes(params: dict, _received: int) -> dict:
    """An image of the configured size, up to 3 channels of float32 (the largest a Frame may hold)."""
    w, h = params["width"], params["height"]
    return {"frames": w * h * 3 * 4 if w and h else UNKNOWN_FRAME_BYTES}


SPEC = NodeSpec(
    type="camera",
    help="Takes one photograph per light state; backends sim, opencv, depthai.",
    params={
        "backend": Param("str", "sim", "camera backend", choices=("sim", "opencv", "depthai")),
        # geometry and calibration (all backends)
        "width": Param("int", 512, "image width (sim, depthai; opencv: requested size)", minimum=0),
        "height": Param("int", 512, "image height", minimum=0),
        "fov_deg": Param("float", 32.0, "horizontal field of view when no intrinsics are given", minimum=1.0,
                         maximum=170.0),
        "intrinsics": Param("list", [], "calibrated [fx, fy, cx, cy] in pixels (empty: from fov_deg)"),
        "pose": Param("list", [], "calibrated world-from-camera 4x4, 16 row-major values (empty: from eye/target)"),
        "eye": Param("list", [0.0, 0.0, 4.0], "camera centre, world frame (metres, subject at the origin)"),
        "target": Param("list", [0.0, 0.0, 0.0], "point the camera looks at"),
        "up": Param("list", [0.0, 1.0, 0.0], "world up"),
        # sensor and photometry
        "exposure_s": Param("float", 0.05, "exposure time", minimum=1e-6),
        "gain": Param("float", 1.0, "analog gain (1 = base ISO)", minimum=0.01),
        "black_level": Param("float", 64.0, "DN of a black pixel", minimum=0.0),
        "bit_depth": Param("int", 16, "sim sensor bit depth", choices=(8, 10, 12, 14, 16)),
        "radiance_scale": Param("float", 2.0e6, "DN per second at gain 1 for unit radiance (0: uncalibrated)",
                                minimum=0.0),
        "e_per_dn": Param("float", 4.0, "sim conversion gain at gain 1 (electrons per DN)", minimum=0.01),
        "read_noise_dn": Param("float", 2.0, "sim read noise", minimum=0.0),
        "noise": Param("bool", True, "sim: shot and read noise"),
        "specular_leak": Param("float", 0.0, "sim: specular passing the crossed polarizer", minimum=0.0, maximum=1.0),
        "diffuse_leak": Param("float", 0.0, "sim: diffuse keeping polarization", minimum=0.0, maximum=1.0),
        "led_radius_deg": Param("float", 0.0, "sim: LED disc radius (0: point LEDs)", minimum=0.0),
        # opencv
        "source": Param("str", "0", "opencv: device index, /dev/video path, video file or image-sequence glob"),
        "mono": Param("bool", False, "convert colour frames to grey"),
        "device_exposure": Param("float", -1.0, "opencv: CAP_PROP_EXPOSURE to set (-1: leave)"),
        "device_gain": Param("float", -1.0, "opencv: CAP_PROP_GAIN to set (-1: leave)"),
        "frame_latency_s": Param("float", 0.05, "opencv live: grab time minus exposure start", minimum=0.0),
        "capture_timeout_s": Param("float", 5.0, "wait this long for a frame exposed after the latch", minimum=0.01),
        # depthai
        "device_id": Param("str", "", "depthai: device id or name (empty: the first found)"),
        "socket": Param("str", "CAM_A", "depthai: camera board socket", choices=("CAM_A", "CAM_B", "CAM_C", "CAM_D")),
        "iso": Param("int", 100, "depthai: sensitivity", minimum=100, maximum=1600),
        "white_balance_k": Param("int", 5500, "depthai: manual white balance", minimum=1000, maximum=12000),
        "fps": Param("float", 10.0, "depthai: sensor frame rate", minimum=1.0),
    },
    publishes={
        "frames": Pub("~/frames", "Frame", "one photograph per light state"),
        "notices": Pub("~/notices", "FrameNotice", "receipts for the light controller"),
    },
    subscribes={
        "session": Sub("/lights/session", "SessionStart"),
        "state": Sub("/lights/state", "LightState"),
    },
    frame_bytes=frame_bytes,
)
