"""How a message looks in Foxglove and Lichtblick: the mapping ``bag convert --to foxglove`` and the
``foxglove_bridge`` node share.

A message's images (a 2-D array, or 3-D with 1, 3 or 4 channels, at least 8 x 8 pixels; the maps of a Maps
message) become ``foxglove.RawImage`` messages, everything else JSON (:func:`split_message`). Pixels
(:func:`raw_image`): 8-bit mono/RGB/RGBA and 16-bit and float32 mono are exact (``mono8``, ``rgb8``,
``rgba8``, ``mono16``, ``32FC1``, little-endian). Foxglove has no 16-bit or float colour encoding, so those
become ``rgb8`` for display: 16-bit RGB keeps its high byte; float RGB is normalised, unit vectors as
``(n + 1) / 2``, everything else sRGB-encoded with its 99.5th percentile at white (NaN black); the rule used
is returned, for the channel's metadata.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .colour import srgb_encode
from .types import VECTOR_MAPS

MIN_IMAGE_PX = 8
JSON_ARRAY_MAX = 4096  # longer arrays are summarised in JSON, not listed

EXACT = "exact"


def is_image(a) -> bool:
    return (isinstance(a, np.ndarray) and a.ndim in (2, 3) and min(a.shape[:2]) >= MIN_IMAGE_PX
            and (a.ndim == 2 or a.shape[2] in (1, 3, 4)))


def raw_image(name: str, a: np.ndarray) -> tuple[str, int, bytes, str]:
    """``(encoding, step, data, rule)`` of one image for a foxglove.RawImage (module docstring)."""
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    h, w = a.shape[:2]
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    if a.ndim == 2:
        if a.dtype == np.uint8:
            return "mono8", w, np.ascontiguousarray(a).tobytes(), EXACT
        if a.dtype == np.uint16:
            return "mono16", 2 * w, np.ascontiguousarray(a, dtype="<u2").tobytes(), EXACT
        if a.dtype.kind == "f":
            return "32FC1", 4 * w, np.ascontiguousarray(a, dtype="<f4").tobytes(), EXACT
        raise ValueError(f"{name}: no Foxglove encoding for a {a.dtype} image")
    channels = a.shape[2]
    if a.dtype == np.uint8:
        return ("rgb8" if channels == 3 else "rgba8"), channels * w, np.ascontiguousarray(a).tobytes(), EXACT
    if a.dtype == np.uint16:
        return "rgb8", 3 * w, np.ascontiguousarray(a[..., :3] >> 8, dtype=np.uint8).tobytes(), "16-bit high byte"
    if a.dtype.kind != "f":
        raise ValueError(f"{name}: no Foxglove encoding for a {a.dtype} image")
    rgb = np.nan_to_num(a[..., :3].astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    if name in VECTOR_MAPS:
        v, rule = (rgb + 1) / 2, "(n + 1) / 2"
    else:
        pos = rgb[rgb > 0]
        white = float(np.percentile(pos, 99.5)) if pos.size else 1.0
        v, rule = srgb_encode(rgb / max(white, 1e-12)), f"sRGB of value / {white:.6g}"
    return "rgb8", 3 * w, np.rint(np.clip(v, 0, 1) * 255).astype(np.uint8).tobytes(), rule


def plain_json(v):
    """A message field as JSON: arrays listed when small, summarised when large; bytes summarised."""
    if isinstance(v, np.ndarray):
        if v.size <= JSON_ARRAY_MAX:
            return np.where(np.isfinite(v), v, None).tolist() if v.dtype.kind == "f" else v.tolist()
        return {"dtype": v.dtype.str, "shape": list(v.shape)}
    if isinstance(v, (bytes, bytearray, memoryview)):
        return {"bytes": len(v)}
    if isinstance(v, dict):
        return {str(k): plain_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain_json(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def split_message(msg) -> tuple[dict[str, np.ndarray], dict]:
    """``(images, rest)`` of a decoded message: its image arrays by field (a dict of maps by map name), and
    every other field as JSON."""
    images, rest = {}, {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, dict) and v and all(isinstance(x, np.ndarray) for x in v.values()) \
                and any(is_image(x) for x in v.values()):
            images.update({k: x for k, x in v.items() if is_image(x)})
            rest[f.name] = {k: plain_json(x) for k, x in v.items() if not is_image(x)}
        elif is_image(v):
            images[f.name] = v
        else:
            rest[f.name] = plain_json(v)
    return images, rest


def image_topic(topic: str, name: str, images: int) -> str:
    """Where an image of a message on ``topic`` goes: the topic itself for a message's only image (a Frame's),
    ``<topic>/<name>`` when it has several (``separated/specular``, ``maps/beckmann_m``)."""
    return topic if images == 1 and name in ("image", "frame") else f"{topic}/{name}"


def json_topic(topic: str, has_images: bool) -> str:
    """Where the JSON rest of a message goes: ``<topic>/meta`` beside its images, else the topic."""
    return f"{topic}/meta" if has_images else topic


def json_schema(schema: str, body: dict) -> dict:
    """A JSON Schema for a message type's JSON body, titled ``lightstage.<schema>``."""
    return {"title": f"lightstage.{schema}", "type": "object", "properties": {k: {} for k in body}}
