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
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from messages.types import Frame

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


def _manifest_path(folder: Path) -> Path:
    for name in ("manifest.yaml", "manifest.yml", "manifest.json"):
        if (folder / name).exists():
            return folder / name
    raise ManifestError(f"{folder}: no manifest.yaml or manifest.json")


def read_image(path: Path) -> np.ndarray:
    """A linear image as stored (uint8/uint16/float32), RGB channel order."""
    import cv2
    if path.suffix.lower() == ".exr":
        from nodes.roughness.mapfiles import read_exr
        return read_exr(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ManifestError(f"{path}: cannot read image")
    if img.ndim == 3:
        img = img[..., 2::-1] if img.shape[2] >= 3 else img[..., 0]  # BGR(A) -> RGB
    return np.ascontiguousarray(img)


def looks_gamma_encoded(img: np.ndarray) -> bool:
    """Heuristic: 8-bit data as bright as an sRGB photo (the median lit pixel above mid-grey).

    Linear light-stage photographs exposed to keep highlights are dark in the
    mid-tones; their sRGB encodings are not (0.39 linear becomes 168 of 255).
    """
    if img.dtype != np.uint8:
        return False
    v = img[img > 0]
    return v.size > 0 and float(np.median(v)) > 128


def load_folder(folder: Path, *, progress=None) -> CaptureFolder:
    """Read and check a capture folder (see module docstring)."""
    import yaml
    from messages.layouts import LayoutError, layout_from_spec
    from messages.patterns import PatternError, pattern_set

    folder = Path(folder)
    mpath = _manifest_path(folder)
    where = str(mpath)
    try:
        doc = json.loads(mpath.read_text()) if mpath.suffix == ".json" else yaml.safe_load(mpath.read_text())
    except (ValueError, yaml.YAMLError) as exc:
        raise ManifestError(f"{where}: not valid {mpath.suffix[1:].upper()}: {exc}") from None
    if not isinstance(doc, dict):
        raise ManifestError(f"{where}: expected a mapping at the top")
    if doc.get("format", FORMAT) != FORMAT:
        raise ManifestError(f"{where}: format {doc.get('format')!r} is not {FORMAT!r}")

    def need(key, types, where_=where, d=doc):
        if key not in d:
            raise ManifestError(f"{where_}: missing field {key!r}")
        v = d[key]
        if not isinstance(v, types) or (isinstance(v, bool) and types is not bool):
            raise ManifestError(f"{where_}: field {key!r} has the wrong type ({type(v).__name__})")
        return v

    spec = need("layout", str)
    lpath = folder / spec
    try:
        layout = layout_from_spec(str(lpath) if lpath.exists() else spec)
    except LayoutError as exc:
        raise ManifestError(f"{where}: layout {spec!r}: {exc}") from None
    if "layout_hash" in doc and doc["layout_hash"] != layout.hash:
        raise ManifestError(f"{where}: layout {spec!r} has hash {layout.hash}, the manifest says "
                            f"{doc['layout_hash']}: not the layout these photographs were taken with")
    try:
        patterns = tuple(doc["patterns"]) if "patterns" in doc else pattern_set(need("pattern_set", str))
    except PatternError as exc:
        raise ManifestError(f"{where}: {exc}") from None
    from messages.patterns import CATALOG
    for p in patterns:
        if p not in CATALOG:
            raise ManifestError(f"{where}: unknown pattern id {p!r} (known: {', '.join(CATALOG)})")
    bit_depth = need("bit_depth", int)
    if bit_depth not in (8, 16):
        raise ManifestError(f"{where}: bit_depth must be 8 or 16, got {bit_depth}")
    cam = need("camera_model", dict)
    intr = need("intrinsics", list, f"{where}: camera_model", cam)
    if len(intr) == 4:
        fx, fy, cx, cy = intr
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float)
    elif len(intr) == 9:
        K = np.asarray(intr, float).reshape(3, 3)
    else:
        raise ManifestError(f"{where}: camera_model.intrinsics needs 4 ([fx, fy, cx, cy]) or 9 values")
    pose_v = need("pose", list, f"{where}: camera_model", cam)
    if len(pose_v) != 16:
        raise ManifestError(f"{where}: camera_model.pose needs 16 values (4x4 row-major), got {len(pose_v)}")
    pose = np.asarray(pose_v, float).reshape(4, 4)
    radiance_scale = float(cam.get("radiance_scale", 0.0) or 0.0)
    noise = dict(cam.get("noise", {}) or {})
    defaults = doc.get("defaults", {}) or {}
    frames_doc = need("frames", list)
    session = str(doc.get("session", folder.name))
    camera = str(doc.get("camera", "cam0"))
    out = CaptureFolder(folder, session, camera, layout, patterns, bit_depth, K, pose,
                        dict(doc.get("calibration", {}) or {}), [], [], dict(doc.get("scene", {}) or {}))
    seen = set()
    shape = None
    for i, fd in enumerate(frames_doc):
        fwhere = f"{where}: frames[{i}]"
        if not isinstance(fd, dict):
            raise ManifestError(f"{fwhere}: expected a mapping")
        fname = need("file", str, fwhere, fd)
        pattern = need("pattern", str, fwhere, fd)
        pol = need("polarization", str, fwhere, fd)
        if pattern not in CATALOG:
            raise ManifestError(f"{fwhere} ({fname}): unknown pattern id {pattern!r} (known: {', '.join(CATALOG)})")
        if pattern not in patterns:
            raise ManifestError(f"{fwhere} ({fname}): pattern {pattern!r} is not in the pattern set "
                                f"{list(patterns)}")
        if pol not in ("cross", "parallel"):
            raise ManifestError(f"{fwhere} ({fname}): polarization must be cross or parallel, got {pol!r}")
        if (pattern, pol) in seen:
            raise ManifestError(f"{fwhere} ({fname}): a second {pol} photograph of pattern {pattern!r}")
        seen.add((pattern, pol))
        values = {}
        for key in FRAME_FIELDS:
            v = fd.get(key, defaults.get(key))
            if v is None and key == "gain":
                v = 1.0
            if v is None and key == "black_level":
                v = 0.0
            if v is None and key != "white_level":
                raise ManifestError(f"{fwhere} ({fname}): missing {key!r} (give it in the frame or in defaults)")
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ManifestError(f"{fwhere} ({fname}): {key} must be a number, got {v!r}")
            values[key] = v
        ipath = folder / fname
        if not ipath.exists():
            raise ManifestError(f"{fwhere}: image file {fname!r} does not exist in {folder}")
        img = read_image(ipath)
        if shape is None:
            shape = img.shape
        elif img.shape != shape:
            raise ManifestError(f"{fwhere} ({fname}): image is {img.shape}, the first one is {shape}")
        if values["white_level"] is None:
            values["white_level"] = float(np.iinfo(img.dtype).max) if img.dtype.kind == "u" else float("inf")
        if img.dtype == np.uint8:
            msg = f"{fname}: 8-bit image; ratios of gradient photographs need linear, high bit depth data"
            if looks_gamma_encoded(img):
                msg += " (and it looks gamma-encoded: linearise it first)"
            out.warnings.append(msg)
        sat = int(np.sum(np.any(img >= values["white_level"], axis=-1) if img.ndim == 3 else img >= values["white_level"]))
        if sat:
            out.saturated_pixels[fname] = sat
        out.frames.append(Frame(camera=camera, pattern=pattern, polarization=pol, step=i,
                                exposure_s=float(values["exposure_s"]), gain=float(values["gain"]),
                                black_level=float(values["black_level"]), white_level=float(values["white_level"]),
                                bit_depth=16 if img.dtype == np.uint16 else 8 if img.dtype == np.uint8 else 32,
                                intrinsics=K.ravel().tolist(), pose=pose.ravel().tolist(), noise=noise,
                                radiance_scale=radiance_scale, backend="folder", image=img, session=session))
        out.files.append(fname)
        if progress:
            progress(i + 1, len(frames_doc))
    missing = [f"{p}/{pol}" for p in patterns for pol in ("cross", "parallel") if (p, pol) not in seen]
    if "full/cross" in missing or "full/parallel" in missing:
        raise ManifestError(f"{where}: the 'full' pattern is needed in both polarizations; missing "
                            f"{', '.join(missing)}")
    if missing:
        out.warnings.append(f"missing photographs: {', '.join(missing)} (the maps that need them are omitted)")
    if shape is not None and "width" in cam and (shape[1], shape[0]) != (cam["width"], cam.get("height")):
        raise ManifestError(f"{where}: camera_model says {cam['width']}x{cam.get('height')}, images are "
                            f"{shape[1]}x{shape[0]}")
    for w in out.warnings:
        warnings.warn(w, stacklevel=2)
    return out


def export_session(recording, session: str, out: Path, *, camera: str | None = None, fmt: str = "png",
                   progress=None) -> list[Path]:
    """Write a recorded session's frames as capture folders (one per camera); returns the folders."""
    from messages.wire import decode
    from messages.recording import open_recording

    rec = open_recording(recording)
    start = None
    frames: dict[str, dict[tuple[str, str], object]] = {}
    msgs = [m for m in rec.messages() if m.schema in ("SessionStart", "Frame")]
    for i, m in enumerate(msgs):
        msg, _ = decode([m.topic.encode(), *m.payload()])
        if msg.session != session:
            continue
        if m.schema == "SessionStart":
            start = msg
        elif camera is None or msg.camera == camera:
            frames.setdefault(msg.camera, {})[(msg.pattern, msg.polarization)] = msg  # a retried step: the later
        if progress:
            progress(i + 1, len(msgs))
    if start is None:
        known = sorted({s for s in rec.metadata if s.startswith("session:")})
        raise ValueError(f"session {session!r} has no SessionStart in {rec.files[0]} (sessions: "
                         f"{', '.join(k.split(':', 1)[1] for k in known) or 'none'})")
    if not frames:
        raise ValueError(f"session {session!r} has no frames" + (f" from camera {camera!r}" if camera else ""))
    written = []
    for cam, shots in sorted(frames.items()):
        folder = out if len(frames) == 1 else out / cam.replace("/", "_")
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
    from nodes.roughness.mapfiles import write_exr, write_png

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


def process_folder(folder: Path, out_root: Path | None, *, workers: int | None = None, progress=None):
    """A capture folder through the roughness node's own path: separation, then the pipeline.

    Returns (MapsResult, sidecar, CaptureFolder).
    """
    from nodes.roughness.pipeline import SessionInfo, process
    from nodes.separator.separate import PairError, separate

    cap = load_folder(folder, progress=progress)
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
    info = SessionInfo(session=cap.session, camera=cap.camera, layout=cap.layout, patterns=cap.patterns,
                       bit_depth=cap.bit_depth, K=cap.K, pose=cap.pose, noise=noise or {}, units=units,
                       extra={"source_folder": str(Path(folder).resolve()), "warnings": cap.warnings,
                              "saturated_by_file": cap.saturated_pixels, "calibration": cap.calibration,
                              "scene": cap.scene, "backend": "sim" if cap.scene else "folder"})
    result, sidecar = process(info, frames, out_root=out_root, workers=workers)
    return result, sidecar, cap
