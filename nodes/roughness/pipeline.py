"""One camera's session, from separated photographs to map files: the single code path of the
roughness node and of ``lightstage process``."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightstage.messages.layouts import Layout
from lightstage.messages.names import check_session_id, inside, path_component
from lightstage.messages.types import worse_linearity
from lightstage.messages.patterns import compile_program, program_from_emission, program_from_levels
from .estimate import Capture, MapsResult, estimate_maps
from .lut import LUT_VERSION, get_lut
from .mapfiles import write_maps


@dataclass
class SessionInfo:
    session: str
    camera: str
    layout: Layout
    patterns: tuple[str, ...]
    bit_depth: int
    K: np.ndarray
    pose: np.ndarray
    noise: dict = field(default_factory=dict)
    units: str = "radiance"
    extra: dict = field(default_factory=dict)  # goes to the sidecar
    distortion: list = field(default_factory=list)
    #: the rig as measured, when it differs from the layout the levels were compiled for (reprocessing with a
    #: calibrated rig file): the decoder then inverts what those levels emit on it
    decode_layout: Layout | None = None
    #: per colour channel, the full pattern's emission relative to its mono one (messages.rig.Rig.channel_balance)
    channel_balance: list | None = None
    #: (patterns, LEDs) what each LED emitted per pattern, when a foreign rig says so: decoded exactly
    emission: np.ndarray | None = None


def session_info(start, layout: Layout, camera: str, frames: dict, rig=None) -> SessionInfo:
    """The SessionInfo of one camera's session from its SessionStart and separated frames (the roughness
    node's and ``lightstage batch``'s): geometry, noise and units from the frames, calibration and scene from
    the start; ``rig`` (a ``messages.rig.Rig``) decodes on its measured layout instead."""
    any_f = next(iter(frames.values()))
    cal = start.calibration
    balance = rig.channel_balance() if rig else cal.get("channel_balance")
    return SessionInfo(session=start.session, camera=camera, layout=layout, patterns=tuple(start.patterns),
                       bit_depth=start.bit_depth, K=np.asarray(any_f.intrinsics).reshape(3, 3),
                       pose=np.asarray(any_f.pose).reshape(4, 4), noise=dict(any_f.noise), units=any_f.units,
                       extra={"scene": start.scene, "calibration": cal, "backend": start.backend,
                              "rig": rig.describe() if rig else cal.get("rig") or {}},
                       distortion=list(getattr(any_f, "distortion", []) or []),
                       decode_layout=rig.layout() if rig else None,
                       channel_balance=balance if isinstance(balance, list) else None)


_PROGRAMS: dict[tuple, tuple] = {}


def program_and_lut(layout: Layout, patterns, bit_depth: int, decode_layout: Layout | None = None,
                    emission: np.ndarray | None = None):
    """Program (the levels compiled for ``layout``, decoded on ``decode_layout`` if given, or exactly the
    ``emission`` a foreign rig showed) and its lookup table, kept in memory across sessions."""
    target = decode_layout if decode_layout is not None else layout
    shown = None if emission is None else np.asarray(emission, dtype=np.float64)
    key = (layout.hash, target.hash, tuple(patterns), bit_depth,
           None if shown is None else hashlib.sha256(shown.tobytes()).hexdigest())
    if key not in _PROGRAMS:
        if shown is not None:
            prog = program_from_emission(target, patterns, shown, bit_depth=bit_depth)
            _PROGRAMS[key] = (prog, get_lut(prog, target))
            return _PROGRAMS[key]
        prog = compile_program(layout, patterns, bit_depth)
        if target.hash != layout.hash:
            if target.n != layout.n:
                raise ValueError(f"the rig has {target.n} lights, the session's layout {layout.n}")
            prog = program_from_levels(target, patterns, prog.levels, bit_depth, prog.scale)
        _PROGRAMS[key] = (prog, get_lut(prog, target))
    return _PROGRAMS[key]


def process(info: SessionInfo, frames: dict, *, out_root: Path | None, workers: int | None = None,
            min_confidence: float = 0.5, progress=None, write_textures: bool = False,
            exr_compression: str = "zip") -> tuple[MapsResult, dict]:
    """Estimate the maps of one camera's session; write them under ``out_root`` if given.

    ``frames`` maps pattern id -> what the separator made of it: a SeparatedFrame message or the
    separator's ``Separated`` (``specular``, ``diffuse`` and ``saturated`` are used).
    ``progress(stage, done, total)``, if given, hears of the stages ``table``, ``estimate`` (tiles) and
    ``write`` (maps) as they advance. ``write_textures`` adds the DCC textures (``mapfiles``);
    ``exr_compression`` is the maps' (``mapfiles.EXR_COMPRESSIONS``).
    """
    t0 = time.monotonic()
    if progress is not None:
        progress("table", 0, 1)
    program, lut = program_and_lut(info.layout, info.patterns, info.bit_depth, info.decode_layout, info.emission)
    if progress is not None:
        progress("table", 1, 1)
    decoded_on = info.decode_layout if info.decode_layout is not None else info.layout
    sat = None
    for f in frames.values():
        if f.saturated is not None:
            sat = f.saturated.astype(bool) if sat is None else (sat | f.saturated.astype(bool))
    linearity = worse_linearity(*[getattr(f, "linearity", "linear") for f in frames.values()])
    full = frames.get("full")
    scale_map = getattr(full, "exposure_scale", None) if full is not None else None
    cap = Capture({p: f.specular for p, f in frames.items()}, {p: f.diffuse for p, f in frames.items()}, info.K,
                  info.pose, saturated=sat, noise=info.noise or None, scale_map=scale_map, linearity=linearity,
                  distortion=list(info.distortion))
    result = estimate_maps(cap, program, lut, workers=workers, min_confidence=min_confidence, progress=progress)
    balance = info.channel_balance
    if balance and "diffuse_albedo" in result.maps and result.maps["diffuse_albedo"].ndim == 3 \
            and result.maps["diffuse_albedo"].shape[2] == len(balance):
        # the LEDs' colours tinted what the diffuse received; the patterns only compensated their mono gains
        result.maps["diffuse_albedo"] /= np.asarray(balance, dtype=np.float32)
    warnings = []
    if linearity == "nonlinear":
        warnings.append("the photographs are not linear (tone-mapped or gamma-encoded, no response curve): every "
                        "pixel is flagged nonlinear and none is valid")
    elif linearity == "unknown":
        warnings.append("8-bit photographs of a camera that does not say they are linear: check the maps, or "
                        "measure a response curve")
    if "valid" in result.maps and not result.maps["valid"].any():
        warnings.append("no pixel is valid (see the flags map for why)")
    sidecar = {"format": "lightstage-maps/1", "session": info.session, "camera": info.camera,
               "layout_hash": decoded_on.hash, "layout_name": decoded_on.name, "lights": decoded_on.n,
               "layout": decoded_on.to_dict(), "captured_layout_hash": info.layout.hash,
               "geometry": {"distortion": [float(x) for x in info.distortion],
                            "view_vectors": "from undistorted pixel coordinates (the photographs are not resampled)"
                            if any(info.distortion) else "pinhole (no lens distortion given)"},
               "program_hash": program.hash, "pattern_set": list(info.patterns), "bit_depth": info.bit_depth,
               "lut_version": lut.version, "lut_method": lut.method, "units": info.units,
               "complete": result.complete, "missing_patterns": result.missing, "omitted_maps": result.omitted,
               "labels": result.labels, "intrinsics": np.asarray(info.K).ravel().tolist(),
               "pose": np.asarray(info.pose).ravel().tolist(), "saturated_pixels": int(sat.sum()) if sat is not None
               else 0, "estimate_s": round(time.monotonic() - t0, 3), "software": _version(),
               "photometry": {"linearity": linearity, "hdr": scale_map is not None}, **info.extra}
    sidecar["warnings"] = list(sidecar.get("warnings", [])) + warnings
    if out_root is not None:
        folder = inside(out_root, check_session_id(info.session), path_component(info.camera, "camera name"))
        sidecar = write_maps(folder, result.maps, sidecar, progress=progress, write_textures=write_textures,
                             workers=workers, exr_compression=exr_compression)
        sidecar["folder"] = str(Path(folder).resolve())  # absolute: the caller's working folder is not the node's
    return result, sidecar


def _version() -> str:
    try:
        from importlib.metadata import version
        return f"lightstage {version('lightstage')} ({LUT_VERSION})"
    except Exception:  # noqa: BLE001 - not installed as a package
        return f"lightstage (source) ({LUT_VERSION})"
