"""Map files of one camera in one session: float32 EXR, 16-bit PNG previews, a JSON sidecar, and on request
the textures DCC tools expect.

Folder ``<root>/<session>/<camera>/``:

* ``<map>.exr``: float32, ZIP-compressed (or another lossless compression:
  :data:`EXR_COMPRESSIONS`); single-channel maps as channel
  ``Y``, three-channel maps as ``R, G, B`` (normals: x, y, z of the unit
  vector in the world frame; diffuse albedo: linear R, G, B, with the
  ``chromaticities`` of its colour space when it is known: the simulator's is
  linear Rec.709/sRGB primaries, D65; a real camera's raw RGB is not
  colour-corrected and says so in ``lightstage_colour_space``).
* No NaN or infinity in any file (:func:`fill_unmeasured`): where a map has no
  estimate, scalar maps hold 0, normals world +z (towards the default camera),
  tangents world +x; ``valid.png`` (and ``flags``, ``confidence``) say which
  pixels are measured. NaN would spread through a DCC tool's filtering and
  mip-mapping; finite values that are merely not trusted stay as measured.
* ``<map>.png``: 16-bit previews: normals in the OpenGL convention (world +Y
  up, green up), ``(n + 1) / 2``; albedos sRGB-encoded after scaling their
  99.5th percentile to white; roughness, sigma and the other scalar maps linear
  in [0, ``PREVIEW_LINEAR``]; background (flag ``no_signal``) black, and the
  maps that mean something only where the lobe was measured (roughness,
  normals, view angle) black outside ``valid``. The scale of each preview is in
  the sidecar (``previews``). ``flags`` and ``valid`` as 8-bit PNG of their
  exact values.
* ``maps.json``: session, camera, layout hash, LUT version, what each map
  means, units and conventions, the fill policy, completeness, files, summary
  statistics.
* ``textures/`` (``write_textures``): what a metallic-roughness (glTF, GGX)
  material takes: ``base_color.png`` (diffuse albedo, sRGB), ``roughness.png``
  (perceptual roughness sqrt(GGX alpha) in [0, 1], linear), ``specular.png``
  (rho_s in [0, 1], linear), ``normal_object_gl.png`` (world-space normal map,
  OpenGL: +Y up) and ``normal_tangent_gl.png`` (the image plane as the surface:
  tangent x = image right, bitangent = image up, normal towards the camera;
  OpenGL: green up). Unmeasured texels take the median of the valid ones (a
  flat, typical material, not a hole).

:func:`read_exr` reads the maps back (for ``lightstage report`` and tests).
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from lightstage.messages.colour import REC709, all_channels, any_channel, srgb_encode
from lightstage.messages.types import VECTOR_MAPS

PREVIEW_LINEAR = {"sigma": 0.6, "beckmann_m": 1.0, "ggx_alpha": 1.0, "m_uncertainty": 0.1, "lobe_tail": 1.0, "lobe_tail_uncertainty": 1.0, "beckmann_m1": 1.0, "beckmann_m2": 1.0,
                  "sigma1": 0.6, "sigma2": 0.6, "confidence": 1.0, "view_angle": 90.0}
NORMALS = VECTOR_MAPS
ALBEDOS = ("specular_albedo", "specular_albedo_coeff", "diffuse_albedo")
#: meaningful only where the lobe was measured: their previews are black outside ``valid``
LOBE_MAPS = ("specular_normal", "tangent", "sigma", "sigma1", "sigma2", "beckmann_m", "beckmann_m1", "beckmann_m2",
             "ggx_alpha", "m_uncertainty", "lobe_tail", "lobe_tail_uncertainty", "view_angle",
             "specular_albedo_coeff")
#: what a map holds where it has no estimate (NaN in the estimator)
FILL = {"specular_normal": (0.0, 0.0, 1.0), "diffuse_normal": (0.0, 0.0, 1.0), "tangent": (1.0, 0.0, 0.0)}
FILL_POLICY = ("no NaN or infinity in the files: where a map has no estimate, scalar maps hold 0, normals "
               "(0, 0, 1) (world +z, towards the default camera), tangents (1, 0, 0); valid, flags and confidence "
               "say which pixels are measured")


def fill_unmeasured(name: str, arr: np.ndarray) -> np.ndarray:
    """``arr`` with its non-finite values replaced by the map's fill (:data:`FILL`, else 0); the same array
    when it has none."""
    if arr.dtype.kind != "f":
        return arr
    bad = ~np.isfinite(arr)
    if not bad.any():
        return arr
    out = arr.copy()
    if arr.ndim == 3 and name in FILL:
        rows = any_channel(bad)
        out[rows] = np.asarray(FILL[name], dtype=arr.dtype)
    else:
        out[bad] = 0
    return out


#: The EXR compressions a map can be written with, all lossless: name -> (OpenEXR's constant, what it costs). The
#: costs are ``python -m lightstage.tools.bench.maps``'s: every file of a 2048^2 orange's session (13 EXRs and the
#: PNG previews) on one thread, zip 7.2 s and 177 MB of EXR.
EXR_COMPRESSIONS = {
    "zip": ("ZIP_COMPRESSION", "what VFX pipelines expect; every EXR reader reads it"),
    "rle": ("RLE_COMPRESSION", "0.64x zip's time, 1.18x its size; every EXR reader reads it"),
    "none": ("NO_COMPRESSION", "0.58x zip's time, 1.8x its size; every EXR reader reads it"),
    "zstd": ("ZSTD_COMPRESSION", "0.85x zip's time, 0.62x its size; readers of OpenEXR 3.5 and later"),
    "htj2k": ("HTJ2K32_COMPRESSION", "0.69x zip's time, 0.56x its size; readers of OpenEXR 3.4 and later"),
}
#: What the choice is, for the node's parameter and the command line.
EXR_COMPRESSION_HELP = "the EXR maps' compression, all lossless: " + "; ".join(
    f"{k}: {why}" for k, (_, why) in EXR_COMPRESSIONS.items())


def compression_constant(name: str):
    """OpenEXR's constant for a name of :data:`EXR_COMPRESSIONS` (ValueError naming the choices, or the OpenEXR
    version a compression needs, otherwise)."""
    import OpenEXR

    if name not in EXR_COMPRESSIONS:
        raise ValueError(f"EXR compression {name!r} is not one of {', '.join(EXR_COMPRESSIONS)}")
    constant = getattr(OpenEXR, EXR_COMPRESSIONS[name][0], None)
    if constant is None:
        raise ValueError(f"EXR compression {name!r} is not in this OpenEXR ({getattr(OpenEXR, '__version__', '?')}): "
                         f"{EXR_COMPRESSIONS[name][1]}")
    return constant


def write_exr(path: Path, arr: np.ndarray, attributes: dict | None = None,
              chromaticities: tuple[float, ...] | None = None, compression: str = "zip") -> None:
    """One float32 map; ``attributes`` as ``lightstage_<key>`` strings; ``chromaticities`` (the standard EXR
    attribute: red, green, blue, white x, y) for colour data in a known colour space; ``compression`` one of
    :data:`EXR_COMPRESSIONS`."""
    import OpenEXR

    arr = np.ascontiguousarray(arr, dtype=np.float32)
    header = {"compression": compression_constant(compression), "type": OpenEXR.scanlineimage}
    if chromaticities is not None:
        header["chromaticities"] = tuple(float(c) for c in chromaticities)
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


def preview_scale(name: str, arr: np.ndarray, shown: np.ndarray | None = None) -> dict:
    """How :func:`preview` maps ``arr`` to [0, 1] (written to the sidecar's ``previews``)."""
    if arr.dtype == np.uint8:
        return {"encoding": "exact values, 8-bit"}
    if name in NORMALS:
        return {"encoding": "(n + 1) / 2, world frame, OpenGL convention (+Y up)"}
    a = arr if shown is None else arr[shown]
    if name in ALBEDOS:
        pos = a[np.isfinite(a) & (a > 0)]
        white = float(np.percentile(pos, 99.5)) if pos.size else 1.0
        return {"encoding": "sRGB-encoded value / white", "white": white}
    top = PREVIEW_LINEAR.get(name)
    if top is None:
        fin = a[np.isfinite(a)]
        top = max(float(fin.max()), 1e-12) if fin.size else 1.0
    return {"encoding": "linear value / white", "white": float(top)}


def preview(name: str, arr: np.ndarray, shown: np.ndarray | None = None, scale: dict | None = None) -> np.ndarray:
    """The preview image of a map: uint16 (or uint8 for flags/valid), RGB or grey, no NaN; pixels outside
    ``shown`` (bool, H x W) black. ``scale``: :func:`preview_scale` of the same arguments, if already known."""
    if arr.dtype == np.uint8:
        return arr
    scale = preview_scale(name, arr, shown) if scale is None else scale
    a = arr.astype(np.float32)  # a copy, then worked on in place (the same float32 operations, fewer temporaries)
    np.nan_to_num(a, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    if name in NORMALS:
        a += 1
        a /= 2
    elif name in ALBEDOS:
        a /= max(scale["white"], 1e-12)
        a = srgb_encode(a)
    else:
        a /= scale["white"]
    np.clip(a, 0, 1, out=a)
    a *= 65535
    out = np.rint(a, out=a).astype(np.uint16)
    if shown is not None:
        out[~shown] = 0
    return out


def preview_mask(name: str, maps: dict) -> np.ndarray | None:
    """Where the preview of ``name`` shows the map: not background, and for lobe maps only where valid."""
    flags, valid = maps.get("flags"), maps.get("valid")
    shown = None
    if flags is not None:
        from .estimate import FLAGS
        shown = (flags & FLAGS["no_signal"]) == 0
    if name in LOBE_MAPS and valid is not None:
        shown = valid.astype(bool) if shown is None else shown & valid.astype(bool)
    return shown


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


def _write_map(folder: Path, name: str, maps: dict, attrs: dict, colour: dict, compression: str) -> tuple[dict, dict]:
    """One map's EXR (not for uint8 maps) and PNG preview: (its ``files`` entry, its preview scale)."""
    arr = maps[name]
    entry = {}
    if arr.dtype != np.uint8:
        is_colour = name == "diffuse_albedo" and arr.ndim == 3
        write_exr(folder / f"{name}.exr", fill_unmeasured(name, arr),
                  {**attrs, "map": name, **({"colour_space": colour["name"]} if is_colour else {})},
                  chromaticities=colour["chromaticities"] if is_colour else None, compression=compression)
        entry["exr"] = f"{name}.exr"
    shown = preview_mask(name, maps)
    scale = preview_scale(name, arr, shown)
    write_png(folder / f"{name}.png", preview(name, arr, shown, scale))
    entry["png"] = f"{name}.png"
    entry["shape"] = list(arr.shape)
    return entry, scale


def write_maps(folder: Path, maps: dict, sidecar: dict, progress=None, write_textures: bool = False,
               workers: int | None = None, exr_compression: str = "zip") -> dict:
    """Write every map (EXR + PNG preview) and the sidecar, and with ``write_textures`` the DCC textures;
    returns the sidecar as written. ``progress("write", maps_written, maps)`` is called as maps finish.
    ``exr_compression``: one of :data:`EXR_COMPRESSIONS` (checked before anything is written).

    Maps are written by ``workers`` threads (default: one per core, at most 4): the EXR compression, the PNG
    encoding and numpy's loops release the GIL, and writing, not estimating, is most of the time from a
    session's last photograph to its maps on disk.
    """
    compression_constant(exr_compression)  # an unknown or unavailable one is refused before any file
    folder.mkdir(parents=True, exist_ok=True)
    attrs = {k: sidecar.get(k, "") for k in ("session", "camera", "layout_hash", "lut_version")}
    colour = colour_space(sidecar)
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, workers)
    with ThreadPoolExecutor(workers) as pool:
        written = {name: pool.submit(_write_map, folder, name, maps, attrs, colour, exr_compression)
                   for name in maps}
        for i, _ in enumerate(as_completed(written.values())):
            if progress is not None and i + 1 < len(maps):
                progress("write", i + 1, len(maps))
        done = {name: f.result() for name, f in written.items()}  # the first error, if any, is raised here
    files = {name: entry for name, (entry, _) in done.items()}
    previews = {name: scale for name, (_, scale) in done.items()}
    doc = dict(sidecar, files=files, previews=previews, summary=summarise(maps), conventions={
        "frame": "world: x right, y up, z towards the default camera; camera: OpenCV (x right, y down, z forward)",
        "normals": "unit vectors in the world frame; PNG previews in the OpenGL convention (+Y up), (n + 1) / 2",
        "albedo_previews": "sRGB-encoded, 99.5th percentile at white (each preview's white: previews)",
        "previews": "background (flag no_signal) black; roughness, normal and lobe maps black outside valid",
        "roughness_model": "Torrance-Sparrow, Beckmann m (RMS slope) and GGX alpha; see messages/brdf.py",
        "exr": f"float32, {exr_compression.upper()}; one channel Y or R, G, B",
        "unmeasured": FILL_POLICY,
        "colour": colour["name"]})
    if write_textures:
        doc["textures"] = write_dcc_textures(folder / "textures", maps, np.asarray(sidecar.get("pose", np.eye(4)),
                                                                                   float).reshape(4, 4))
    tmp = folder / "maps.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True, default=str))
    os.replace(tmp, folder / "maps.json")
    if progress is not None:
        progress("write", len(maps), len(maps))
    return doc


def colour_space(sidecar: dict) -> dict:
    """The colour space of the RGB maps: the simulator renders linear Rec.709; a camera's raw RGB is its own
    (no colour correction is applied), so it gets no chromaticities."""
    if sidecar.get("backend") == "sim":
        return {"name": "linear Rec.709 (sRGB primaries, D65)", "chromaticities": REC709}
    return {"name": "camera RGB, linear, not colour-corrected (primaries unknown)", "chromaticities": None}


def _median_fill(arr: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``arr`` with the pixels outside ``valid`` (and non-finite ones) set to the median of the valid ones."""
    ok = valid & (all_channels(np.isfinite(arr)) if arr.ndim == 3 else np.isfinite(arr))
    out = arr.astype(np.float32, copy=True)
    fill = np.median(arr[ok], axis=0) if ok.any() else np.zeros(arr.shape[2:], np.float32)
    out[~ok] = fill
    return out


def tangent_space_normals(normals: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World-frame normals in the image plane's tangent frame, OpenGL convention: x = image right, y = image
    up, z = towards the camera (a flat card facing the camera is (0, 0, 1)). ``pose`` is world-from-camera
    (camera axes: OpenCV, x right, y down, z forward)."""
    R = np.asarray(pose, float)[:3, :3]
    tbn = np.stack([R[:, 0], -R[:, 1], -R[:, 2]], axis=0)  # rows: right, up, back towards the camera
    return (normals.astype(np.float32) @ tbn.T.astype(np.float32))


def write_dcc_textures(folder: Path, maps: dict, pose: np.ndarray) -> dict:
    """The textures of a metallic-roughness (GGX) material from the measured maps (module docstring);
    returns what each file holds."""
    folder.mkdir(parents=True, exist_ok=True)
    valid = maps["valid"].astype(bool) if "valid" in maps else np.ones(maps["diffuse_albedo"].shape[:2], bool)
    out = {}

    def png(name: str, v: np.ndarray, what: str) -> None:
        write_png(folder / f"{name}.png", np.rint(np.clip(v, 0, 1) * 65535).astype(np.uint16))
        out[name] = what

    albedo = maps["diffuse_albedo"]
    signal = preview_mask("diffuse_albedo", maps)
    png("base_color", srgb_encode(_median_fill(albedo, signal if signal is not None else valid)),
        "diffuse albedo, sRGB-encoded, 16-bit")
    if "ggx_alpha" in maps:
        png("roughness", np.sqrt(np.clip(_median_fill(maps["ggx_alpha"], valid), 0, 1)),
            "perceptual roughness sqrt(GGX alpha) (glTF: alpha = roughness^2), linear, 16-bit")
    if "specular_albedo_coeff" in maps:
        png("specular", _median_fill(maps["specular_albedo_coeff"], valid),
            "specular reflectance at normal incidence rho_s, linear, 16-bit")
    if "specular_normal" in maps:
        n = _median_fill(maps["specular_normal"], valid)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        png("normal_object_gl", (n + 1) / 2, "world-space normals, OpenGL (+Y up), (n + 1) / 2, 16-bit")
        t = tangent_space_normals(n, pose)
        png("normal_tangent_gl", (t + 1) / 2,
            "tangent-space normals of the image plane (x right, y up, z towards the camera), OpenGL, 16-bit")
    return out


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
