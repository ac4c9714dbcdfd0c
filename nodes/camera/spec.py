from lightstage.nodes.runtime.spec import UNKNOWN_FRAME_BYTES, NodeSpec, Param, Pub, Sub


def frame_bytes(params: dict, _received: int) -> dict:
    """An image of the configured size, up to 3 channels of float32 (the largest a Frame may hold)."""
    w, h = params["width"], params["height"]
    return {"frames": w * h * 3 * 4 if w and h else UNKNOWN_FRAME_BYTES}


SPEC = NodeSpec(
    type="camera",
    help="Takes one photograph per light state; backends sim, opencv, depthai.",
    params={
        "backend": Param("str", "sim", "camera backend", choices=("sim", "opencv", "depthai", "pylon")),
        # geometry and calibration (all backends)
        "width": Param("int", 512, "image width (sim, depthai; opencv: requested size)", minimum=0),
        "height": Param("int", 512, "image height", minimum=0),
        "fov_deg": Param("float", 32.0, "horizontal field of view when no intrinsics are given", minimum=1.0,
                         maximum=170.0),
        "rig": Param("str", "", "rig file (lightstage calibrate): this camera's size, intrinsics, distortion, pose and "
                     "response curve, by the node's name; they replace the parameters below"),
        "intrinsics": Param("list", [], "calibrated [fx, fy, cx, cy] in pixels (empty: from fov_deg)"),
        "distortion": Param("list", [], "lens distortion [k1, k2, p1, p2, k3] (OpenCV's model; empty: none)"),
        "pose": Param("list", [], "calibrated world-from-camera 4x4, 16 row-major values (empty: from eye/target)"),
        "eye": Param("list", [0.0, 0.0, 4.0], "camera centre, world frame (metres, subject at the origin)"),
        "target": Param("list", [0.0, 0.0, 0.0], "point the camera looks at"),
        "up": Param("list", [0.0, 1.0, 0.0], "world up"),
        # sensor and photometry
        "exposure_s": Param("float", 0.05, "exposure time", minimum=1e-6),
        "gain": Param("float", 1.0, "analog gain (1 = base ISO)", minimum=0.01),
        "black_level": Param("float", 64.0, "DN of a black pixel (raw DN for raw Bayer data); -1: measure it from a "
                             "dark frame while the lights are off before each session", minimum=-1.0),
        "bit_depth": Param("int", 16, "sim sensor bit depth", choices=(8, 10, 12, 14, 16)),
        "radiance_scale": Param("float", 2.0e6, "DN per second at gain 1 for unit radiance (0: uncalibrated)",
                                minimum=0.0),
        "e_per_dn": Param("float", 4.0, "sim conversion gain at gain 1 (electrons per DN)", minimum=0.01),
        "read_noise_dn": Param("float", 2.0, "sim read noise", minimum=0.0),
        "noise": Param("bool", True, "sim: shot and read noise"),
        "specular_leak": Param("float", 0.0, "sim: specular passing the crossed polarizer", minimum=0.0, maximum=1.0),
        "diffuse_leak": Param("float", 0.0, "sim: diffuse keeping polarization", minimum=0.0, maximum=1.0),
        "led_radius_deg": Param("float", 0.0, "sim: LED disc radius (0: point LEDs)", minimum=0.0),
        "truth": Param("str", "", "sim: a rig file saying what the simulated world really is (LED positions, gains, "
                       "dead LEDs, this camera's lens and pose, polarizer leaks) where the rig's belief differs"),
        "realtime": Param("bool", False, "sim: deliver a photograph when a triggered camera would (the lights' latch + "
                          "their settle time + the exposure + readout_s), not as soon as it is computed (capture "
                          "benchmarks; otherwise only the settle time is waited for)"),
        "readout_s": Param("float", 0.0, "sim, realtime: sensor readout after the exposure", minimum=0.0),
        "supersample": Param("int", 1, "sim: rays per pixel along each axis (sub-pixel calibration targets)",
                             minimum=1, maximum=8),
        # exposure sets (HDR) and linearity
        "exposures": Param("list", [], "photograph every light state at these exposures (s) and merge them (HDR); "
                           "empty: exposure_s alone"),
        "auto_exposure": Param("bool", False, "HDR: add shorter exposures while highlights clip and longer ones while "
                               "the darkest lit pixels are noise (camera/exposure.py)"),
        "max_brackets": Param("int", 4, "auto_exposure: at most this many exposures per light state", minimum=1,
                              maximum=16),
        "bracket_ratio": Param("float", 4.0, "auto_exposure: factor between exposures", minimum=1.5),
        "response_curve": Param("str", "", "measured response curve (lightstage calibrate response) that makes 8-bit "
                                "frames linear"),
        "linearity": Param("str", "auto", "what the pixel values are: auto (what the backend says, checked on the "
                           "first frame of every session), linear or nonlinear",
                           choices=("auto", "linear", "nonlinear")),
        "pixel_format": Param("str", "", "opencv: V4L2 FOURCC to ask for (Y16, Y10, GREY; empty: leave); pylon: "
                              "PixelFormat (Mono12, Mono16, BayerRG12 ...; empty: Mono12)"),
        # opencv
        "source": Param("str", "0", "opencv: device index, /dev/video path, video file or image-sequence glob"),
        "mono": Param("bool", False, "convert colour frames to grey"),
        "device_exposure": Param("float", -1.0, "opencv: CAP_PROP_EXPOSURE to set (-1: leave)"),
        "device_gain": Param("float", -1.0, "opencv: CAP_PROP_GAIN to set (-1: leave)"),
        "frame_latency_s": Param("float", 0.05, "opencv live: grab time minus exposure start", minimum=0.0),
        "capture_timeout_s": Param("float", 5.0, "wait this long for a frame exposed after the latch", minimum=0.01),
        # depthai
        "device_id": Param("str", "", "depthai: device id or name; pylon: serial number (empty: the first found)"),
        "socket": Param("str", "CAM_A", "depthai: camera board socket", choices=("CAM_A", "CAM_B", "CAM_C", "CAM_D")),
        "iso": Param("int", 100, "depthai: sensitivity", minimum=100, maximum=1600),
        "white_balance_k": Param("int", 5500, "depthai: manual white balance", minimum=1000, maximum=12000),
        "fps": Param("float", 10.0, "depthai: sensor frame rate", minimum=1.0),
        "depthai_output": Param("str", "raw", "depthai: raw (packed Bayer, linear) or isp (8-bit tone-mapped: "
                                "nonlinear, flagged)", choices=("raw", "isp")),
        "bayer": Param("str", "RGGB", "colour filter of raw data (depthai, pylon Bayer formats): RGGB, BGGR, GRBG, "
                       "GBRG, or mono for sensors without one", choices=("RGGB", "BGGR", "GRBG", "GBRG", "mono")),
        # pylon
        "gain_db": Param("float", 0.0, "pylon: analog gain in dB (-1: leave the camera's)", minimum=-1.0),
        "trigger": Param("str", "software", "pylon: software (a trigger per light state) or line1 (the LED "
                         "driver's sync output)", choices=("software", "line1")),
        "emulation_images": Param("str", "", "pylon emulation (PYLON_CAMEMU): folder of images served one per "
                                  "trigger, in name order"),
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
