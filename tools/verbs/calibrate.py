"""`lightstage calibrate ...`: measure what a real rig is, from photographs of known targets.

    lightstage calibrate response SWEEP_FOLDER [--method debevec|robertson] [-o response.json]

An exposure sweep folder holds 8-bit photographs of one static scene at
several exposures and ``sweep.yaml``::

    format: lightstage-sweep/1
    camera: cam0
    frames:
      - {file: t00.png, exposure_s: 0.001}
      - {file: t01.png, exposure_s: 0.002}
      ...

The rig's geometry and lights, in the order a lab runs them (each updates
``RIG``, a ``lightstage-rig/1`` file, in place or into ``-o``)::

    lightstage calibrate init RIG --layout even --camera cam0 --size 640x480 --focal-px 1600 --eye 0,0,1
    lightstage calibrate cameras RIG (--graph ID [--views 12] | --recording FILE)
    lightstage calibrate lights  RIG (--graph ID | --recording FILE [--session S])
    lightstage calibrate gains   RIG (--graph ID | --recording FILE [--session S])
    lightstage calibrate leaks   RIG (--graph ID | --recording FILE [--session S])
    lightstage calibrate check   RIG (--graph ID | --maps FOLDER ...)

With ``--graph`` the verb runs its recipe (``tools/calibration/recipes.py``)
on a running graph that has a recorder, then solves from the finished
recording; ``--recording`` solves from one recorded earlier. ``lights``,
``gains`` and ``leaks`` share the fixture session: the first of them run
with ``--graph`` prints its recording for the others.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .common import fail

SWEEP_FORMAT = "lightstage-sweep/1"


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="measure the rig: camera response curves (and more, see `calibrate -h`)")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    r = verbs.add_parser("response", help="a camera response curve from an exposure sweep (8-bit cameras)",
                         description="Recover a camera's response curve (Debevec & Malik 1997, or Robertson et al. "
                                     "1999, through OpenCV) from 8-bit photographs of a static scene at known "
                                     "exposures. Give the file to the camera node as `response_curve`, or to a "
                                     "capture manifest as camera_model.response_curve.")
    r.add_argument("folder", help="sweep folder: photographs and sweep.yaml")
    r.add_argument("--method", choices=["debevec", "robertson"], default="debevec")
    r.add_argument("-o", "--out", help="where to write the curve (default: FOLDER/response.json)")
    r.set_defaults(func=run_response)

    i = verbs.add_parser("init", help="a rig file from the layout on paper and the nominal cameras",
                         description="Write the starting rig file: the layout's LEDs (nominal positions, unit gains) "
                                     "and each camera's nominal size, focal length and position (looking at the "
                                     "rig centre). The other verbs replace these by measurements.")
    i.add_argument("rig", help="rig file to write")
    i.add_argument("--layout", default="even", help="layout spec (even, even:350, latlong, fibonacci) or file")
    i.add_argument("--radius", type=float, default=None, help="rig radius in metres (default: the layout's)")
    i.add_argument("--camera", action="append", default=[], help="camera name (repeat per camera)")
    i.add_argument("--size", action="append", default=[], help="WIDTHxHEIGHT per camera (default 640x480)")
    i.add_argument("--focal-px", action="append", type=float, default=[], help="focal length in pixels per camera")
    i.add_argument("--eye", action="append", default=[], help="camera position x,y,z in metres per camera")
    i.add_argument("--force", action="store_true", help="overwrite an existing file")
    i.set_defaults(func=run_init)

    for verb, text in (("cameras", "intrinsics, distortion and poses of every camera from ChArUco board views"),
                       ("lights", "LED positions and directions from chrome balls under one LED at a time"),
                       ("gains", "LED gains per colour channel and dead LEDs from a white ball under each LED"),
                       ("leaks", "polarizer leaks per camera from the fixture under full lights"),
                       ("check", "the rig's health: maps of the fixture against its known shape")):
        c = verbs.add_parser(verb, help=text, description=text + ". See `lightstage calibrate -h` for the order.")
        c.add_argument("rig", help="rig file to read and update")
        c.add_argument("-o", "--out", help="write the updated rig here instead (check: the report)")
        c.add_argument("--target", help="target file (lightstage-target/1; default: the embedded fixture and board)")
        c.add_argument("--graph", metavar="ID", help="capture the recipe on this running graph (needs a recorder)")
        c.add_argument("--recording", help="solve from this recording instead of capturing")
        c.add_argument("--session", help="the recording's session (default: the last fitting one)")
        c.add_argument("--interactive", action="store_true", help="prompt before each session (a real rig)")
        c.add_argument("--timeout", type=float, default=900.0, help="per session, seconds")
        if verb == "cameras":
            c.add_argument("--views", type=int, default=12, help="board views to capture")
            c.add_argument("--seed", type=int, default=0, help="(simulator) which board poses")
            c.add_argument("--model", choices=["k1k2p1p2", "full"], default="k1k2p1p2",
                           help="distortion terms (full adds k3: wide lenses)")
        if verb == "check":
            c.add_argument("--maps", action="append", default=[], help="maps folder of a fixture session "
                                                                       "(one per camera)")
        c.set_defaults(func=run_calibration, verb=verb)


def load_sweep(folder: Path) -> tuple[str, list, list[float]]:
    """(camera, 8-bit images, exposures) of a sweep folder; ValueError naming the problem."""
    from lightstage.messages.document import DocumentError, load
    from lightstage.messages.names import UnsafeName, inside
    from lightstage.tools.capture_folder import ManifestError, read_image

    path = folder / "sweep.yaml"
    try:
        doc = load(path.read_text(), str(path))
        fmt = doc.take("format", str, default=SWEEP_FORMAT)
        if fmt != SWEEP_FORMAT:
            raise ValueError(f"{path}: format {fmt!r} is not {SWEEP_FORMAT!r}")
        camera = doc.take("camera", str, default="cam0")
        images, exposures = [], []
        for i, node in doc.items_list("frames"):
            fd = doc.doc_at("frames", i, node)
            name = fd.take("file", str)
            exposures.append(fd.take("exposure_s", float, above=0.0))
            fd.finish()
            img = read_image(inside(folder, name))
            if img.dtype.name != "uint8":
                raise ValueError(f"{path}: frames[{i}] ({name}) is {img.dtype}: a response curve is measured on "
                                 f"8-bit photographs (16-bit ones are linear already)")
            images.append(img)
        doc.finish()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (DocumentError, ManifestError, UnsafeName) as exc:
        raise ValueError(str(exc)) from None
    return camera, images, exposures


def run_response(args) -> int:
    from lightstage.nodes.camera.response import ResponseError, calibrate

    folder = Path(args.folder)
    try:
        camera, images, exposures = load_sweep(folder)
        curve = calibrate(images, exposures, method=args.method, camera=camera)
    except (ValueError, ResponseError) as exc:
        return fail(str(exc), 2)
    out = Path(args.out) if args.out else folder / "response.json"
    curve.save(out)
    print(json.dumps({"response_curve": str(out), "camera": camera, "method": curve.method,
                      "photographs": len(images), "usable": list(curve.usable), "residual": curve.residual}))
    if curve.residual > 0.05:
        print(f"warning: the photographs disagree with one curve by {curve.residual:.1%} (median): was the scene "
              f"static and the exposures right?", file=sys.stderr)
    return 0


# ------------------------------------------------------------------ geometry and lights


def run_init(args) -> int:
    from dataclasses import replace

    import numpy as np

    from lightstage.messages.geometry import look_at_pose
    from lightstage.messages.layouts import LayoutError, layout_from_spec
    from lightstage.messages.rig import RigCamera, RigError, from_layout

    path = Path(args.rig)
    if path.exists() and not args.force:
        return fail(f"{path} exists (give --force to overwrite it)", 2)
    try:
        layout = layout_from_spec(args.layout)
        cams = {}
        n = len(args.camera)
        for key, values in (("--size", args.size), ("--focal-px", args.focal_px), ("--eye", args.eye)):
            if values and len(values) != n:
                raise ValueError(f"{key} given {len(values)} times for {n} camera(s)")
        for k, name in enumerate(args.camera):
            w, h = (int(x) for x in (args.size[k] if args.size else "640x480").lower().split("x"))
            f = args.focal_px[k] if args.focal_px else 2.5 * w
            eye = [float(x) for x in (args.eye[k] if args.eye else "0,0,1").split(",")]
            if len(eye) != 3:
                raise ValueError(f"--eye {args.eye[k]!r}: give x,y,z")
            pose = look_at_pose(np.array(eye), target=np.asarray(layout.subject_offset, float))
            cams[name] = RigCamera(name, (w, h), (f, f, w / 2, h / 2), tuple(pose.ravel()))
        rig = from_layout(layout, cameras=cams)
        if args.radius is not None:  # the same directions on a sphere of another size
            if args.radius <= 0:
                raise ValueError(f"--radius must be > 0, got {args.radius}")
            c = np.asarray(rig.center)
            rig = replace(rig, radius=float(args.radius)).with_lights(positions=c + rig.directions * args.radius)
    except (ValueError, LayoutError, RigError) as exc:
        return fail(str(exc), 2)
    rig.save(path)
    print(json.dumps({"rig": str(path), "lights": rig.n, "cameras": list(cams), "hash": rig.hash}))
    return 0


def run_calibration(args) -> int:
    from lightstage.messages.rig import RigError, load_rig
    from lightstage.messages.targets import TargetError, load_target
    from lightstage.tools.calibration.frames import CalibrationError
    from lightstage.tools.client import GraphClient, GraphError

    try:
        rig = load_rig(args.rig)
        target = load_target(args.target)
        if args.verb == "check":
            report = _check(args, rig, target)
            text = json.dumps(report)
            if args.out:
                Path(args.out).write_text(json.dumps(report, indent=1))
            print(text)
            return 0 if report["healthy"] else 1
        if bool(args.graph) == bool(args.recording):
            raise ValueError("give either --graph (capture now) or --recording (captured before)")
        recording, session = (Path(args.recording), args.session) if args.recording else \
            _capture(GraphClient(args.graph), args, rig, target)
        rig, summary = SOLVERS[args.verb](rig, target, recording, session, args)
    except (ValueError, RigError, TargetError, CalibrationError, GraphError, OSError) as exc:
        return fail(f"calibrate {args.verb}: {exc}", 2)
    out = rig.save(args.out or args.rig)
    print(json.dumps({"calibration": args.verb, "rig": str(out), "hash": rig.hash, "recording": str(recording),
                      **summary}))
    return 0


def _capture(client, args, rig, target):
    import numpy as np

    from lightstage.tools.calibration.recipes import camera_views, fixture_session, run_sessions

    eyes = [c.pose_matrix[:3, 3] - np.asarray(rig.center) for c in rig.cameras.values()]
    sessions = camera_views(args.views, target.board, eyes, seed=args.seed) if args.verb == "cameras" else \
        [fixture_session()]
    recording, results = run_sessions(client, sessions, interactive=args.interactive, timeout_s=args.timeout)
    print(f"recorded {len(results)} session(s) in {recording}", file=sys.stderr)
    return recording, (None if args.verb == "cameras" else results[-1]["session"])


def _sessions(recording, wanted_set: str):
    """(session id, SessionShots) of a recording's sessions of a pattern set (``olat``: any with one-light
    patterns), in capture order, read in one pass."""
    from lightstage.tools.calibration.frames import CalibrationError, read_sessions

    def wanted(start):
        return start.pattern_set == wanted_set or (wanted_set == "olat" and "olat" in start.pattern_set)

    out = list(read_sessions(recording, wanted).items())
    if not out:
        raise CalibrationError(f"{recording}: no {wanted_set} session")
    return out


def _solve_cameras(rig, target, recording, session, args):
    from lightstage.messages.rig import RigCamera
    from lightstage.tools.calibration.cameras import detect, solve_rig

    sessions = _sessions(recording, "full")
    if session:
        sessions = [s for s in sessions if s[0] == session] or sessions
    detections: dict[str, dict] = {}
    sizes = {}
    for v, (sid, shots) in enumerate(sessions):
        for cam, cs in shots.cameras.items():
            det = detect(cs.image("full", "parallel"), target.board)
            if det is not None:
                detections.setdefault(cam, {})[v] = det
                sizes[cam] = cs.size
    models = solve_rig(detections, target.board, sizes, model=getattr(args, "model", "k1k2p1p2"))
    residuals = {}
    for name, m in models.items():
        old = rig.cameras.get(name)
        fx, fy, cx, cy = m.K[0, 0], m.K[1, 1], m.K[0, 2], m.K[1, 2]
        cam = RigCamera(name, tuple(m.size), (float(fx), float(fy), float(cx), float(cy)),
                        tuple(float(x) for x in m.pose.ravel()), tuple(float(x) for x in m.distortion),
                        old.response_curve if old else "", old.specular_leak if old else 0.0,
                        old.diffuse_leak if old else 0.0)
        rig = rig.with_camera(cam)
        residuals[name] = m.residuals
    summary = {"views": len(sessions), "cameras": residuals}
    return rig.with_calibration("cameras", summary), summary


def _fixture(rig, target, shots):
    """Camera geometries, the fixture's pose located from the ``full`` photographs, the board's corners."""
    import numpy as np

    from lightstage.tools.calibration.fixture import CameraGeometry, locate_all

    cams = {c: CameraGeometry.from_rig(rig, c) for c in shots.cameras if c in rig.cameras}
    if not cams:
        raise ValueError(f"the session's cameras ({', '.join(shots.cameras)}) are not in the rig file: "
                         f"calibrate the cameras first")
    full = {c: shots.cameras[c].image("full", "parallel") for c in cams}
    T, notes, corners = locate_all(full, cams, target)
    lights = rig.calibrations.get("lights", {})
    if lights.get("session") == shots.start.session and "fixture_pose" in lights:
        # the lights calibration refined this session's fixture pose with every highlight (~0.1 mm against
        # the board's ~0.5 mm): the white ball is where it says
        T = np.asarray(lights["fixture_pose"], dtype=np.float64).reshape(4, 4)
    return cams, T, notes, corners


def _balls(target, T, kind):
    centers = target.centers_in(T)
    return [(centers[i], s.radius) for i, s in target.of_kind(kind)]


def _fixture_shots(recording, session):
    from lightstage.tools.calibration.frames import read_session
    return read_session(recording, session) if session else _sessions(recording, "olat")[-1][1]


def _solve_lights(rig, target, recording, session, args):
    import numpy as np

    from lightstage.tools.calibration.lights import olat_images, solve_lights

    shots = _fixture_shots(recording, session)
    cams, T, located, corners = _fixture(rig, target, shots)
    nominal = rig.positions if rig.positions is not None else \
        np.asarray(rig.center) + rig.radius * rig.directions
    images = {c: olat_images(shots.cameras[c], "parallel") for c in cams}
    res = solve_lights(images, cams, target, T, nominal, rig_center=rig.center, rig_radius=rig.radius,
                       subject_center=rig.center, corners=corners)
    summary = {"fixture": located, **res.summary(), "session": shots.start.session,
               "fixture_pose": [round(float(x), 9) for x in res.world_from_board.ravel()]}
    clipped = sum(int(sat.any()) for c in cams for (p, pol), sat in shots.cameras[c].saturated.items()
                  if pol == "parallel" and p.startswith("led:"))
    if clipped:  # a clipped lobe's centroid moves: ~0.25 deg on the simulated rig
        summary["notes"] = summary["notes"] + [
            f"{clipped} one-light photographs clip (chrome highlights): photograph with an exposure set "
            f"(the cameras' `exposures: [long, long / 20]`) for directions to 0.1 deg"]
    rig = rig.with_lights(positions=res.positions)
    return rig.with_calibration("lights", summary), summary


def _solve_gains(rig, target, recording, session, args):
    import numpy as np

    from lightstage.tools.calibration.gains import solve_gains

    if "lights" not in rig.calibrations:
        raise ValueError("calibrate the lights first: the gains are measured at the LEDs' measured positions")
    shots = _fixture_shots(recording, session)
    cams, T, _, _ = _fixture(rig, target, shots)
    diffuse = _balls(target, T, "diffuse")
    images = {c: {int(p[4:]): img for (p, pol), img in shots.cameras[c].images.items()
                  if pol == "cross" and p.startswith("led:")} for c in cams}
    positions = rig.positions if rig.positions is not None else np.asarray(rig.center) + rig.radius * rig.directions
    res = solve_gains(images, cams, diffuse[0], positions, subject_center=rig.center)
    ok = res.measured & ~res.dead
    gains = rig.channel_gains.copy()
    if res.channel_gains.shape[1] == gains.shape[1]:
        gains[ok] = res.channel_gains[ok]
    else:  # a mono camera: one gain for every channel
        gains[ok] = res.channel_gains[ok].mean(axis=1, keepdims=True)
    present = rig.present & ~res.dead
    summary = res.summary()
    rig = rig.with_lights(channel_gains=gains, present=present)
    return rig.with_calibration("gains", summary), summary


def _solve_leaks(rig, target, recording, session, args):
    from dataclasses import replace

    from lightstage.tools.calibration.leaks import leaks_of

    shots = _fixture_shots(recording, session)
    cams, T, _, _ = _fixture(rig, target, shots)
    chrome, diffuse = _balls(target, T, "chrome"), _balls(target, T, "diffuse")
    summary = {}
    for c, g in cams.items():
        cs = shots.cameras[c]
        leaks = leaks_of(cs.image("full", "cross"), cs.image("full", "parallel"), g, chrome, diffuse[0])
        rig = rig.with_camera(replace(rig.cameras[c], specular_leak=round(leaks["specular_leak"], 6),
                                      diffuse_leak=round(leaks["diffuse_leak"], 6)))
        summary[c] = {k: round(v, 6) for k, v in leaks.items()}
    summary = {"cameras": summary}
    return rig.with_calibration("leaks", summary), summary


SOLVERS = {"cameras": _solve_cameras, "lights": _solve_lights, "gains": _solve_gains, "leaks": _solve_leaks}


def _check(args, rig, target) -> dict:
    from lightstage.tools.calibration.check import check_maps
    from lightstage.tools.calibration.recipes import check_session, run_sessions
    from lightstage.tools.client import GraphClient
    from lightstage.tools.verbs.capture import find_node

    folders = [Path(f) for f in args.maps]
    if args.graph:
        client = GraphClient(args.graph)
        pattern_set = client.command(find_node(client, "light_controller", None), "status")["pattern_set"]
        _, results = run_sessions(client, [check_session(pattern_set)], interactive=args.interactive,
                                  timeout_s=args.timeout, maps=True)
        folders += [Path(m["folder"]) for m in results[-1].get("maps", {}).values()]
    if not folders:
        raise ValueError("give --graph (capture the fixture now) or --maps FOLDER (its maps)")
    return check_maps(folders, rig, target)

