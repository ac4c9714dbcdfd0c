"""One camera's session, from separated photographs to map files: the single code path of the
roughness node and of ``lightstage process``."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from messages.layouts import Layout
from messages.names import check_session_id, inside, path_component
from messages.types import worse_linearity
from messages.patterns import compile_program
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


_PROGRAMS: dict[tuple, tuple] = {}


def program_and_lut(layout: Layout, patterns, bit_depth: int):
    """Compiled program and its lookup table, kept in memory across sessions."""
    key = (layout.hash, tuple(patterns), bit_depth)
    if key not in _PROGRAMS:
        prog = compile_program(layout, patterns, bit_depth)
        _PROGRAMS[key] = (prog, get_lut(prog, layout))
    return _PROGRAMS[key]


def process(info: SessionInfo, frames: dict, *, out_root: Path | None, workers: int | None = None,
            min_confidence: float = 0.5) -> tuple[MapsResult, dict]:
    """Estimate the maps of one camera's session; write them under ``out_root`` if given.

    ``frames`` maps pattern id -> what the separator made of it: a SeparatedFrame message or the
    separator's ``Separated`` (``specular``, ``diffuse`` and ``saturated`` are used).
    """
    t0 = time.monotonic()
    program, lut = program_and_lut(info.layout, info.patterns, info.bit_depth)
    sat = None
    for f in frames.values():
        if f.saturated is not None:
            sat = f.saturated.astype(bool) if sat is None else (sat | f.saturated.astype(bool))
    linearity = worse_linearity(*[getattr(f, "linearity", "linear") for f in frames.values()])
    full = frames.get("full")
    scale_map = getattr(full, "exposure_scale", None) if full is not None else None
    cap = Capture({p: f.specular for p, f in frames.items()}, {p: f.diffuse for p, f in frames.items()}, info.K,
                  info.pose, saturated=sat, noise=info.noise or None, scale_map=scale_map, linearity=linearity)
    result = estimate_maps(cap, program, lut, workers=workers, min_confidence=min_confidence)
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
               "layout_hash": info.layout.hash, "layout_name": info.layout.name, "lights": info.layout.n,
               "layout": info.layout.to_dict(),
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
        sidecar = write_maps(folder, result.maps, sidecar)
        sidecar["folder"] = str(folder)
    return result, sidecar


def _version() -> str:
    try:
        from importlib.metadata import version
        return f"lightstage {version('lightstage')} ({LUT_VERSION})"
    except Exception:  # noqa: BLE001 - not installed as a package
        return f"lightstage (source) ({LUT_VERSION})"
