"""Capture folders: linear photographs plus a manifest, the exchange format of offline processing.

``lightstage bag export`` writes them from a recording; ``lightstage process``
reads them, whether they came from this software or from another light stage.
A folder holds the images (16-bit PNG or TIFF, or float EXR, all linear) and
``manifest.yaml`` (or ``manifest.json``)::

    format: lightstage-capture/1
    session: my-orange              # optional; default: the folder's name
    camera: cam0                    # optional
    layout: even                    # generated (even[:N], latlong[:RxP], fibonacci[:N]) or a file next to
                                    # the manifest (.csv / .json, see messages/layouts.py)
    layout_hash: 360795d17ac8060e   # optional: checked against the layout
    rig: rig.yaml                   # optional, a file in the folder (lightstage calibrate): decode on its
                                    # measured layout (then `layout:` may be left out: the levels were
                                    # compiled for the rig), its leaks, lens distortion and colour balance
    emission:                       # optional, a foreign rig's own drive: what each LED emitted per pattern
      full: [0.021, 0.020, ...]     # (one number per LED, relative units); the decoder inverts exactly this
    pattern_set: isotropic          # or `patterns: [full, x, y, z, q0, q1, q2]`
    bit_depth: 16                   # LED drive resolution the patterns were shown at (8 or 16)
    calibration: {specular_leak: 0.0, diffuse_leak: 0.0}
    camera_model:
      intrinsics: [fx, fy, cx, cy]  # pixels (or the 9 values of K, row-major)
      pose: [16 values]             # world-from-camera 4x4, row-major (OpenCV camera axes)
      radiance_scale: 2.0e6         # DN per second at gain 1 for unit radiance; 0 or absent: uncalibrated
      noise: {e_per_dn: 4.0, read_noise_dn: 2.0}   # optional, for noise-aware confidence
    defaults: {exposure_s: 0.05, gain: 1.0, black_level: 64, white_level: 65535}
    scene: {name: orange}           # optional: the simulator scene of a simulated capture (ground truth for
                                    # `lightstage report` and `render --truth`)
    frames:                         # one entry per photograph; any field of `defaults` may be overridden
      - {file: full_cross.png, pattern: full, polarization: cross}
      - {file: full_parallel.png, pattern: full, polarization: parallel}
      ...

Every problem is reported with the manifest's path and the frame or field.
"""

from __future__ import annotations

import json
import stat
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightstage.messages.colour import any_channel
from lightstage.messages.types import Frame

FORMAT = "lightstage-capture/1"
FRAME_FIELDS = ("exposure_s", "gain", "black_level", "white_level")


class ManifestError(ValueError):
    """A capture folder that cannot be processed (the message names the file and field)."""


@dataclass
class CaptureFolder:
    path: Path
    session: str
    camera: str
    layout: object
    patterns: tuple[str, ...]
    bit_depth: int
    K: np.ndarray
    pose: np.ndarray
    calibration: dict
    frames: list  # Frame messages, as a camera would have sent them (so the separator's code applies)
    files: list[str] = field(default_factory=list)  # the image file of each frame
    scene: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    saturated_pixels: dict[str, int] = field(default_factory=dict)
    rig: object = None  # messages.rig.Rig, when the manifest names one
    emission: np.ndarray | None = None  # (patterns, LEDs), when the manifest gives it


def _manifest_path(folder: Path) -> Path:
    for name in ("manifest.yaml", "manifest.yml", "manifest.json"):
        if (folder / name).exists():
            return folder / name
    raise ManifestError(f"{folder}: no manifest.yaml or manifest.json")


IMAGE_DTYPES = (np.uint8, np.uint16, np.float32)


def read_image(path: Path) -> np.ndarray:
    """A linear image as stored (uint8/uint16/float32), RGB channel order; ManifestError if it is not one."""
    import cv2
    try:
        st = path.stat()
    except OSError as exc:
        raise ManifestError(f"{path}: cannot read image: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ManifestError(f"{path}: not a regular file (a FIFO, device or folder cannot be a photograph)")
    if path.suffix.lower() == ".exr":
        from lightstage.nodes.roughness.mapfiles import read_exr
        try:
            img = read_exr(path)
        except Exception as exc:  # noqa: BLE001 - OpenEXR raises several types for damaged files
            raise ManifestError(f"{path}: not a readable EXR image ({type(exc).__name__}: {exc})") from None
    else:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ManifestError(f"{path}: cannot read image (not a PNG, TIFF or EXR file, or damaged)")
        if img.ndim == 3:
            img = img[..., 2::-1] if img.shape[2] >= 3 else img[..., 0]  # BGR(A) -> RGB
    if img.dtype not in IMAGE_DTYPES or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ManifestError(f"{path}: a {img.dtype} image of shape {img.shape}; photographs must be 8-bit, 16-bit "
                            f"or float32, grey or RGB")
    return np.ascontiguousarray(img)


MANIFEST_KEYS = ("format", "session", "camera", "layout", "layout_hash", "rig", "emission", "pattern_set", "patterns",
                 "bit_depth", "calibration", "camera_model", "defaults", "scene", "frames")
FRAME_KEYS = ("file", "pattern", "polarization", *FRAME_FIELDS)


def _exposure_fields(d, inherited: dict) -> dict:
    """exposure_s, gain, black_level, white_level of a frame (or of the defaults), checked."""
    out = dict(inherited)
    for key, kw in (("exposure_s", {"above": 0.0}), ("gain", {"above": 0.0}), ("black_level", {"minimum": 0.0}),
                    ("white_level", {"above": 0.0})):
        v = d.take(key, float, default=None, **kw)
        if v is not None:
            out[key] = v
    return out


def _pose(d, key: str) -> np.ndarray:
    from lightstage.messages.document import line_of
    pose = np.asarray(d.take(key, list, length=16, minimum=-1e6, maximum=1e6), float).reshape(4, 4)
    R = pose[:3, :3]
    if not np.allclose(pose[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-4) \
            or np.linalg.det(R) <= 0:
        raise ManifestError(f"{d.where}:{line_of(d.raw(key))}: {d.path}.{key}: not a rigid world-from-camera "
                            f"transform (rotation part orthonormal with det +1, last row 0 0 0 1)")
    return pose


def _intrinsics(d, key: str) -> np.ndarray:
    from lightstage.messages.document import line_of
    vals = d.take(key, list, length=(4, 9), minimum=-1e7, maximum=1e7)
    K = np.array([[vals[0], 0, vals[2]], [0, vals[1], vals[3]], [0, 0, 1]], float) if len(vals) == 4 else \
        np.asarray(vals, float).reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] or K[2, 0] or K[2, 1] or K[2, 2] != 1:
        raise ManifestError(f"{d.where}:{line_of(d.raw(key))}: {d.path}.{key}: fx and fy must be > 0 and K upper "
                            f"triangular with K[2][2] = 1, got {K.tolist()}")
    return K


def load_folder(folder: Path, *, progress=None) -> CaptureFolder:
    """Read and check a capture folder (see module docstring); every problem is a ManifestError naming it."""
    from lightstage.messages.document import DocumentError, load as load_doc
    from lightstage.nodes.camera.linearity import assess
    from lightstage.nodes.camera.response import ResponseCurve, ResponseError
    from lightstage.messages.layouts import LayoutError, layout_from_spec
    from lightstage.messages.names import UnsafeName, check_session_id, inside, path_component
    from lightstage.messages.patterns import CATALOG, PatternError, pattern_set

    folder = Path(folder)
    mpath = _manifest_path(folder)
    where = str(mpath)
    try:
        if mpath.stat().st_size > 16 << 20:
            raise ManifestError(f"{where}: a manifest of {mpath.stat().st_size >> 20} MB is not one")
        doc = load_doc(mpath.read_text(), where).expect(*MANIFEST_KEYS)
        fmt = doc.take("format", str, default=FORMAT)
        if fmt != FORMAT:
            raise ManifestError(f"{where}:{doc.line('format')}: format {fmt!r} is not {FORMAT!r}")
        session = doc.take("session", str, default=folder.resolve().name)
        try:
            check_session_id(session)
        except UnsafeName as exc:
            hint = "" if "session" in doc else " (the folder's name is the default: set `session:`)"
            raise ManifestError(f"{where}:{doc.line('session')}: session: {exc}{hint}") from None
        camera = doc.take("camera", str, default="cam0")
        try:
            path_component(camera, "camera")
        except UnsafeName as exc:
            raise ManifestError(f"{where}:{doc.line('camera')}: camera: {exc}") from None
        rig = None
        if "rig" in doc:
            from lightstage.messages.rig import RigError, load_rig
            name = doc.take("rig", str)
            try:
                rig = load_rig(inside(folder, name))
            except (RigError, UnsafeName) as exc:
                raise ManifestError(f"{where}:{doc.line('rig')}: rig: {exc}") from None
        if "layout" in doc or rig is None:
            spec = doc.take("layout", str)
            lpath = folder / spec
            try:
                layout = layout_from_spec(str(inside(folder, spec)) if lpath.exists() else spec)
            except (LayoutError, UnsafeName, ValueError) as exc:
                raise ManifestError(f"{where}:{doc.line('layout')}: layout {spec!r}: {exc}") from None
        else:
            spec, layout = "rig", rig.layout()
        if rig is not None and rig.n != layout.n:
            raise ManifestError(f"{where}:{doc.line('rig')}: the rig has {rig.n} lights, the layout {layout.n}")
        layout_hash = doc.take("layout_hash", str, default=None)
        if layout_hash is not None and layout_hash != layout.hash:
            raise ManifestError(f"{where}:{doc.line('layout_hash')}: layout {spec!r} has hash {layout.hash}, the "
                                f"manifest says {layout_hash}: not the layout these photographs were taken with")
        if ("patterns" in doc) == ("pattern_set" in doc):
            raise ManifestError(f"{where}: give either `pattern_set:` or `patterns:` (one of them)")
        try:
            if "patterns" in doc:
                patterns = tuple(doc.take("patterns", list))
                bad = [p for p in patterns if not isinstance(p, str) or p not in CATALOG]
                if bad:
                    raise ManifestError(f"{where}:{doc.line('patterns')}: unknown pattern id {bad[0]!r} (known: "
                                        f"{', '.join(CATALOG)})")
                if len(set(patterns)) != len(patterns):
                    raise ManifestError(f"{where}:{doc.line('patterns')}: a pattern is listed twice")
            else:
                patterns = pattern_set(doc.take("pattern_set", str))
        except PatternError as exc:
            raise ManifestError(f"{where}:{doc.line('pattern_set')}: {exc}") from None
        bit_depth = doc.take("bit_depth", int, choices=(8, 16))
        emission = None
        if "emission" in doc:
            em = doc.sub("emission").expect(*patterns)
            rows = []
            for p in patterns:
                row = em.take(p, list, length=layout.n, minimum=0.0, maximum=1e9)
                rows.append([float(x) for x in row])
            em.finish()
            emission = np.asarray(rows, dtype=np.float64)
        cal_doc = doc.sub("calibration", default_empty=True)
        rig_leaks = rig.leaks().get(camera, {}) if rig is not None else {}
        calibration = {k: cal_doc.take(k, float, default=float(rig_leaks.get(k, 0.0)), minimum=0.0, maximum=0.5)
                       for k in ("specular_leak", "diffuse_leak")}
        cal_doc.finish()
        cam = doc.sub("camera_model")
        if cam is None:
            raise ManifestError(f"{where}: missing field 'camera_model'")
        K = _intrinsics(cam, "intrinsics")
        pose = _pose(cam, "pose")
        radiance_scale = cam.take("radiance_scale", float, default=0.0, minimum=0.0)
        noise_doc = cam.sub("noise", default_empty=True)
        noise = {}
        for key, kw in (("e_per_dn", {"above": 0.0}), ("read_noise_dn", {"minimum": 0.0})):
            v = noise_doc.take(key, float, default=None, **kw)
            if v is not None:
                noise[key] = v
        noise_doc.finish()
        size = (cam.take("width", int, default=None, minimum=1), cam.take("height", int, default=None, minimum=1))
        declared = cam.take("linearity", str, default="auto", choices=("auto", "linear", "nonlinear"))
        response = None
        if "response_curve" in cam:
            name = cam.take("response_curve", str)
            try:
                response = ResponseCurve.load(inside(folder, name))
            except (ResponseError, UnsafeName) as exc:
                raise ManifestError(f"{where}:{cam.line('response_curve')}: camera_model.response_curve: {exc}") \
                    from None
        cam.finish()
        defaults_doc = doc.sub("defaults", default_empty=True)
        defaults = _exposure_fields(defaults_doc, {"gain": 1.0, "black_level": 0.0})
        defaults_doc.finish()
        scene_doc = doc.sub("scene")
        from lightstage.messages.document import to_python
        scene = to_python(scene_doc.node) if scene_doc is not None else {}
        frame_docs = [doc.doc_at("frames", i, n) for i, n in doc.items_list("frames")]
        doc.finish()
        out = CaptureFolder(folder, session, camera, layout, patterns, bit_depth, K, pose, calibration, [], [], scene,
                            rig=rig, emission=emission)
        seen = set()
        first = None
        for i, fd in enumerate(frame_docs):
            fd.expect(*FRAME_KEYS)
            fname = fd.take("file", str)
            pattern = fd.take("pattern", str)
            pol = fd.take("polarization", str, choices=("cross", "parallel"))
            values = _exposure_fields(fd, defaults)
            fd.finish()
            fwhere = f"{where}:{fd.line('file')}: frames[{i}] ({fname})"
            if pattern not in CATALOG:
                raise ManifestError(f"{fwhere}: unknown pattern id {pattern!r} (known: {', '.join(CATALOG)})")
            if pattern not in patterns:
                raise ManifestError(f"{fwhere}: pattern {pattern!r} is not in the pattern set {list(patterns)}")
            if (pattern, pol) in seen:
                raise ManifestError(f"{fwhere}: a second {pol} photograph of pattern {pattern!r}")
            seen.add((pattern, pol))
            if "exposure_s" not in values:
                raise ManifestError(f"{fwhere}: missing 'exposure_s' (give it in the frame or in defaults)")
            try:
                ipath = inside(folder, fname)
            except UnsafeName as exc:
                raise ManifestError(f"{fwhere}: {exc}: frame files live in the capture folder") from None
            if not ipath.exists():
                raise ManifestError(f"{where}:{fd.line('file')}: frames[{i}]: image file {fname!r} does not exist in "
                                    f"{folder}")
            try:
                img = read_image(ipath)
            except ManifestError as exc:
                raise ManifestError(f"{fwhere}: {exc}") from None
            if first is None:
                first = (img.shape, img.dtype, fname)
            elif img.shape != first[0]:
                raise ManifestError(f"{fwhere}: image is {img.shape}, the first one is {first[0]} ({first[2]})")
            elif img.dtype != first[1]:
                raise ManifestError(f"{fwhere}: a {img.dtype} image, {first[2]} is {first[1]}: every photograph "
                                    f"of a session must have the same bit depth")
            if "white_level" not in values:
                values["white_level"] = float(np.iinfo(img.dtype).max) if img.dtype.kind == "u" else float("inf")
            if values["black_level"] >= values["white_level"]:
                raise ManifestError(f"{fwhere}: black_level {values['black_level']:g} is not below white_level "
                                    f"{values['white_level']:g}")
            if img.dtype.kind == "u" and values["white_level"] > np.iinfo(img.dtype).max:
                raise ManifestError(f"{fwhere}: white_level {values['white_level']:g} is above what a {img.dtype} "
                                    f"image can hold ({np.iinfo(img.dtype).max})")
            bit_depth = 16 if img.dtype == np.uint16 else 8 if img.dtype == np.uint8 else 32
            frame_linearity = "linear" if img.dtype != np.uint8 else "nonlinear"  # 8-bit: nobody vouches for it
            if declared != "auto":
                frame_linearity = declared
            if response is not None and img.dtype == np.uint8:
                img = response.apply(img)
                values.update(black_level=0.0, white_level=response.white)
                noise = noise or response.noise_model()
                frame_linearity = "linearised"
            frame_linearity, findings = assess(img, frame_linearity)
            if findings:
                out.warnings.append(f"{fname}: {'; '.join(findings)}")
            if img.dtype.kind == "f" and not np.isfinite(img).all():
                raise ManifestError(f"{fwhere}: the image holds NaN or infinite values")
            sat = int(np.count_nonzero(any_channel(img >= values["white_level"]) if img.ndim == 3 else
                                      img >= values["white_level"]))
            if sat:
                out.saturated_pixels[fname] = sat
            out.frames.append(Frame(camera=camera, pattern=pattern, polarization=pol, step=i,
                                    exposure_s=values["exposure_s"], gain=values["gain"],
                                    black_level=values["black_level"], white_level=values["white_level"],
                                    bit_depth=bit_depth,
                                    intrinsics=K.ravel().tolist(), pose=pose.ravel().tolist(), noise=noise,
                                    radiance_scale=radiance_scale, backend="folder", image=img, session=session,
                                    linearity=frame_linearity))
            out.files.append(fname)
            if progress:
                progress("read", i + 1, len(frame_docs))
    except DocumentError as exc:
        raise ManifestError(str(exc)) from None
    missing = [f"{p}/{pol}" for p in patterns for pol in ("cross", "parallel") if (p, pol) not in seen]
    if "full/cross" in missing or "full/parallel" in missing:
        raise ManifestError(f"{where}: the 'full' pattern is needed in both polarizations; missing "
                            f"{', '.join(missing)}")
    if missing:
        out.warnings.append(f"missing photographs: {', '.join(missing)} (the maps that need them are omitted)")
    if first is not None and size != (None, None) and (first[0][1], first[0][0]) != size:
        raise ManifestError(f"{where}: camera_model says {size[0]}x{size[1]}, images are "
                            f"{first[0][1]}x{first[0][0]}")
    for w in out.warnings:
        warnings.warn(w, stacklevel=2)
    return out


def export_session(recording, session: str, out: Path, *, camera: str | None = None, fmt: str = "png",
                   progress=None, skip_damaged: bool = False) -> list[Path]:
    """Write a recorded session's frames as capture folders (one per camera); returns the folders.

    A damaged recording is refused (ValueError naming the damage) unless ``skip_damaged``: then what it
    still holds is written, and the folders' manifests say which photographs are missing."""
    from lightstage.messages.wire import decode
    from lightstage.messages.recording import open_recording

    rec = open_recording(recording)
    start = None
    frames: dict[str, dict[tuple[str, str], object]] = {}
    msgs = [m for m in rec.messages() if m.schema in ("SessionStart", "Frame")]
    if rec.damage and not skip_damaged:
        raise ValueError(f"the recording is damaged ({len(rec.damage)} part(s): {rec.damage[0]}{' ...' if len(rec.damage) > 1 else ''}); "
                         f"`--skip-damaged` exports what it still holds")
    from lightstage.messages.recording import RecordingError
    from lightstage.messages.wire import DecodeError
    unreadable = 0
    for i, m in enumerate(msgs):
        try:
            msg, _ = decode([m.topic.encode(), *m.payload()])
        except (RecordingError, DecodeError) as exc:
            unreadable += 1
            if not skip_damaged:
                raise ValueError(f"recorded message {m.sequence} on {m.topic} does not decode ({exc}); "
                                 f"`--skip-damaged` exports the rest") from None
            continue
        if msg.session != session:
            continue
        if m.schema == "SessionStart":
            start = msg
        elif camera is None or msg.camera == camera:
            frames.setdefault(msg.camera, {})[(msg.pattern, msg.polarization)] = msg  # a retried step: the later
        if progress:
            progress("export", i + 1, len(msgs))
    if start is None:
        known = sorted({s for s in rec.metadata if s.startswith("session:")})
        raise ValueError(f"session {session!r} has no SessionStart in {rec.files[0]} (sessions: "
                         f"{', '.join(k.split(':', 1)[1] for k in known) or 'none'})")
    if not frames:
        raise ValueError(f"session {session!r} has no frames" + (f" from camera {camera!r}" if camera else ""))
    from lightstage.messages.names import check_session_id, inside, path_component
    check_session_id(session)
    written = []
    for cam, shots in sorted(frames.items()):
        folder = out if len(frames) == 1 else inside(out, path_component(cam, "camera name"))
        any_f = next(iter(shots.values()))
        write_folder(folder, [(p, pol, f.image, {"exposure_s": f.exposure_s, "gain": f.gain,
                                                "black_level": f.black_level, "white_level": f.white_level})
                              for (p, pol), f in sorted(shots.items())],
                     session=session, camera=cam, layout=start.layout, layout_hash=start.layout_hash,
                     patterns=list(start.patterns), bit_depth=start.bit_depth, calibration=start.calibration,
                     intrinsics=list(any_f.intrinsics), pose=list(any_f.pose), radiance_scale=any_f.radiance_scale,
                     noise=dict(any_f.noise), fmt=fmt, scene=start.scene if start.backend == "sim" else None)
        written.append(folder)
    return written


def write_folder(folder: Path, shots, *, session: str, camera: str, layout: dict | str, patterns: list[str],
                 bit_depth: int, intrinsics, pose, radiance_scale: float = 0.0, noise: dict | None = None,
                 calibration: dict | None = None, layout_hash: str | None = None, fmt: str = "png",
                 scene: dict | None = None) -> Path:
    """Write a capture folder. ``shots``: (pattern, polarization, image, fields) with the
    fields of FRAME_FIELDS; ``layout`` a Layout dict (written to layout.json) or a generated name."""
    import yaml
    from lightstage.nodes.roughness.mapfiles import write_exr, write_png

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if isinstance(layout, dict):
        (folder / "layout.json").write_text(json.dumps(layout))
        layout_ref = "layout.json"
    else:
        layout_ref = layout
    entries = []
    shape = None
    for pattern, pol, image, fields in shots:
        exr = fmt == "exr" or image.dtype.kind == "f"
        name = f"{pattern}_{pol}.{'exr' if exr else 'png'}"
        if exr:
            write_exr(folder / name, image.astype(np.float32))
        else:
            write_png(folder / name, image)
        shape = image.shape
        entries.append({"file": name, "pattern": pattern, "polarization": pol,
                        **{k: float(fields[k]) for k in FRAME_FIELDS if k in fields}})
    manifest = {"format": FORMAT, "session": session, "camera": camera, "layout": layout_ref,
                "patterns": list(patterns), "bit_depth": bit_depth, "calibration": dict(calibration or {}),
                "camera_model": {"intrinsics": [float(x) for x in np.asarray(intrinsics).ravel()],
                                 "pose": [float(x) for x in np.asarray(pose).ravel()],
                                 "radiance_scale": float(radiance_scale), "noise": dict(noise or {})},
                "frames": entries}
    if layout_hash:
        manifest["layout_hash"] = layout_hash
    if scene:
        manifest["scene"] = dict(scene)
    if shape is not None:
        manifest["camera_model"].update(width=int(shape[1]), height=int(shape[0]))
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    return folder


def process_folder(folder: Path, out_root: Path | None, *, workers: int | None = None, progress=None,
                   write_textures: bool = False, exr_compression: str = "zip"):
    """A capture folder through the roughness node's own path: separation, then the pipeline.

    Returns (MapsResult, sidecar, CaptureFolder).
    """
    from lightstage.nodes.roughness.pipeline import SessionInfo, process
    from lightstage.nodes.separator import fused as separator_fused
    from lightstage.nodes.separator.separate import PairError, separate

    cap = load_folder(folder, progress=progress)
    # the separator node's compiled pass, as live (numpy's results to the bit, a third of its time); from numba's
    # cache ~1 s, most of it importing numba, which the estimate imports anyway
    separator_fused.load()
    by = {(f.pattern, f.polarization): f for f in cap.frames}
    file_of = {(f.pattern, f.polarization): name for f, name in zip(cap.frames, cap.files)}
    frames = {}
    noise = None
    units = "radiance"
    for pattern in cap.patterns:
        if (pattern, "cross") not in by or (pattern, "parallel") not in by:
            continue
        c, p = by[(pattern, "cross")], by[(pattern, "parallel")]
        try:
            sep = separate(c, p, specular_leak=float(cap.calibration.get("specular_leak", 0.0)),
                           diffuse_leak=float(cap.calibration.get("diffuse_leak", 0.0)))
        except PairError as exc:
            raise ManifestError(f"{folder}: {file_of[(pattern, 'cross')]} and {file_of[(pattern, 'parallel')]}: "
                                f"{exc}") from None
        frames[pattern] = sep
        noise, units = sep.noise, sep.units
    rig = cap.rig
    distortion = []
    if rig is not None and cap.camera in rig.cameras:
        distortion = list(rig.cameras[cap.camera].distortion)
    info = SessionInfo(session=cap.session, camera=cap.camera, layout=cap.layout, patterns=cap.patterns,
                       bit_depth=cap.bit_depth, K=cap.K, pose=cap.pose, noise=noise or {}, units=units,
                       extra={"source_folder": str(Path(folder).resolve()), "warnings": cap.warnings,
                              "saturated_by_file": cap.saturated_pixels, "calibration": cap.calibration,
                              "scene": cap.scene, "backend": "sim" if cap.scene else "folder",
                              "rig": rig.describe() if rig is not None else {}},
                       distortion=distortion, decode_layout=rig.layout() if rig is not None else None,
                       channel_balance=rig.channel_balance() if rig is not None else None, emission=cap.emission)
    result, sidecar = process(info, frames, out_root=out_root, workers=workers, progress=progress,
                              write_textures=write_textures, exr_compression=exr_compression)
    return result, sidecar, cap
