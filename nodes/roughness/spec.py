from lightstage.nodes.runtime.spec import UNKNOWN_FRAME_BYTES, NodeSpec, Param, Pub, Sub
from .mapfiles import EXR_COMPRESSION_HELP, EXR_COMPRESSIONS

SPEC = NodeSpec(
    type="roughness",
    help="Collects a session's separated frames per camera and computes the reflectance maps.",
    params={
        "output_dir": Param("str", "captures", "maps go to <output_dir>/<session>/<camera>/"),
        "rig": Param("str", "", "decode on this rig file's measured layout instead of the session's (reprocessing "
                     "captures of an uncalibrated rig with its calibration): the levels sent stay the session's"),
        "write_files": Param("bool", True, "write EXR/PNG/JSON map files"),
        "write_textures": Param("bool", False, "also write textures/ for DCC tools: base colour, GGX perceptual "
                                "roughness, specular, object- and tangent-space normal maps (OpenGL)"),
        "exr_compression": Param("str", "zip", EXR_COMPRESSION_HELP, choices=tuple(EXR_COMPRESSIONS)),
        "publish_maps": Param("bool", True, "publish the Maps message (all arrays)"),
        "workers": Param("int", 0, "threads that estimate and write the maps (0: one per core)", minimum=0),
        "min_confidence": Param("float", 0.5, "confidence at which a pixel counts as valid", minimum=0.0,
                                maximum=1.0),
        "hold_max_mb": Param("float", 2048.0, "at most this much of frames waiting for their SessionStart (the "
                             "oldest beyond it are reported and dropped)", minimum=1.0),
        "start_wait_s": Param("float", 10.0, "hold frames of a session whose SessionStart has not arrived yet (it "
                              "travels another way) this long, then report them", minimum=0.0),
        "end_grace_s": Param("float", 30.0, "after SessionEnd, wait up to this long after the last pattern received "
                             "for patterns the session delivered that are still on their way (all in: 1 s), then "
                             "make the maps the others allow",
                             minimum=0.0),
        "exit_when_idle_s": Param("float", 0.0, "batch use (replays): stop once every session seen is done and "
                                  "none has started for this long (0: never)", minimum=0.0),
    },
    publishes={"maps": Pub("/maps", "Maps", "reflectance maps of one camera and session")},
    subscribes={
        "separated": Sub("/separated", "SeparatedFrame"),
        "session": Sub("/lights/session", "SessionStart"),
        "end": Sub("/lights/end", "SessionEnd"),
    },
    # a 3-channel float32 map of a 1-channel float32 plane at worst: 3x the largest frame received
    frame_bytes=lambda params, received: {"maps": 3 * received if received else UNKNOWN_FRAME_BYTES},
)
