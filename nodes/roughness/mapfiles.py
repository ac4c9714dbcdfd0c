"""Map files of one camera in one session: float32 EXR, 16-bit PNG previews, a JSON sidecar.

Folder ``<root>/<session>/<camera>/``:

* ``<map>.exr``: float32, ZIP-compressed; single-channel maps as channel
  ``Y``, three-channel maps as ``R, G, B`` (normals: x, y, z of the unit
  vector in the world frame; diffuse albedo: linear R, G, B);
* ``<map>.png``: 16-bit previews. Normals in the OpenGL convention (world
  +Y up, green up), ``(n + 1) / 2``; albedos sRGB-encoded after scaling the
  99.5th percentile to white; roughness, sigma and confidence linear in
  [0, 1]; ``flags`` and ``valid`` as 8-bit PNG of their exact values;
* ``maps.json``: session, camera, layout hash, LUT version, what each map
  means, units and conventions, completeness, files, summary statistics.

:func:`read_exr` reads the maps back (for ``lightstage report`` and tests).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

PREVIEW_LINEAR = {"sigma": 0.6, "beckmann_m": 1.0, "ggx_alpha": 1.0, "m_uncertainty": 0.1, "lobe_tail": 1.0, "lobe_tail_uncertainty": 1.0, "beckmann_m1": 1.0, "beckmann_m2": 1.0,
                  "sigma1": 0.6, "sigma2": 0.6, "confidence": 1.0, "view_angle": 90.0}
NORMALS = ("specular_normal", "diffuse_normal", "tangent")
ALBEDOS = ("specular_albedo", "specular_albedo_coeff", "diffuse_albedo")


def write_exr(path: Path, arr: np.ndarray, attributes: dict | None = None) -> None:
    import OpenEXR

    arr = np.ascontiguousarray(arr, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        header[f"lightstage_{k}"] = str(v)
    channels = {"RGB": arr} if arr.ndim == 3 and arr.shape[2] == 3 else {"Y": arr if arr.ndim == 2 else arr[..., 0]}
    tmp = path.with_name(path.stem + ".tmp.exr")
    with OpenEXR.File(header, channels) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            return ch["RGB"].pixels.astype(np.float32)
        if {"R", "G", "B"} <= set(ch):
            return np.stack([ch[c].pixels for c in "RGB"], -1).astype(np.float32)
        if "Y" in ch:
            return ch["Y"].pixels.astype(np.float32)
        return next(iter(ch.values())).pixels.astype(np.float32)


def _srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def preview(name: str, arr: np.ndarray) -> np.ndarray:
    """The preview image of a map: uint16 (or uint8 for flags/valid), RGB or grey, no NaN."""
    if arr.dtype == np.uint8:
        return arr
    a = np.nan_to_num(arr.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    if name in NORMALS:
        v = (a + 1) / 2
    elif name in ALBEDOS:
        finite = a[a > 0]
        white = float(np.percentile(finite, 99.5)) if finite.size else 1.0
        v = _srgb(a / max(white, 1e-12))
    else:
        v = a / PREVIEW_LINEAR.get(name, max(float(a.max()), 1e-12))
    return np.rint(np.clip(v, 0, 1) * 65535).astype(np.uint16)


def write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    if img.ndim == 3:
        img = img[..., ::-1]  # OpenCV writes BGR
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(img)):
        raise OSError(f"cannot write {path}")
    os.replace(tmp, path)


def summarise(maps: dict) -> dict:
    valid = maps.get("valid")
    ok = valid.astype(bool) if valid is not None else np.ones(next(iter(maps.values())).shape[:2], bool)
    out = {"pixels": int(ok.size), "valid_pixels": int(ok.sum()), "valid_fraction": round(float(ok.mean()), 4)}
    for name in ("beckmann_m", "sigma", "specular_albedo_coeff", "confidence"):
        if name in maps and ok.any():
            vals = maps[name][ok]
            vals = vals[np.isfinite(vals)]
            if vals.size:
                out[f"{name}_median"] = round(float(np.median(vals)), 5)
    return out


def write_maps(folder: Path, maps: dict, sidecar: dict, progress=None) -> dict:
    """Write every map (EXR + PNG preview) and the sidecar; returns the sidecar as written.
    ``progress("write", maps_written, maps)`` is called after each map."""
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    attrs = {k: sidecar.get(k, "") for k in ("session", "camera", "layout_hash", "lut_version")}
    for i, (name, arr) in enumerate(maps.items()):
        if progress is not None and i:
            progress("write", i, len(maps))
        entry = {}
        if arr.dtype != np.uint8:
            write_exr(folder / f"{name}.exr", arr, {**attrs, "map": name})
            entry["exr"] = f"{name}.exr"
        write_png(folder / f"{name}.png", preview(name, arr))
        entry["png"] = f"{name}.png"
        entry["shape"] = list(arr.shape)
        files[name] = entry
    doc = dict(sidecar, files=files, summary=summarise(maps), conventions={
        "frame": "world: x right, y up, z towards the default camera; camera: OpenCV (x right, y down, z forward)",
        "normals": "unit vectors in the world frame; PNG previews in the OpenGL convention (+Y up), (n + 1) / 2",
        "albedo_previews": "sRGB-encoded, 99.5th percentile at white",
        "roughness_model": "Torrance-Sparrow, Beckmann m (RMS slope) and GGX alpha; see messages/brdf.py",
        "exr": "float32, ZIP; one channel Y or R, G, B"})
    tmp = folder / "maps.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True, default=str))
    os.replace(tmp, folder / "maps.json")
    if progress is not None:
        progress("write", len(maps), len(maps))
    return doc


def read_maps(folder: Path) -> tuple[dict, dict]:
    """(maps, sidecar) of a folder written by :func:`write_maps`."""
    import cv2

    doc = json.loads((folder / "maps.json").read_text())
    maps = {}
    for name, entry in doc["files"].items():
        if "exr" in entry:
            maps[name] = read_exr(folder / entry["exr"])
        else:
            maps[name] = cv2.imread(str(folder / entry["png"]), cv2.IMREAD_UNCHANGED)
    return maps, doc
