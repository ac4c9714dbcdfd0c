"""A recording as Foxglove and Lichtblick display it (``lightstage bag convert REC --to foxglove OUT``).

The recorder writes msgpack channels with no schema those viewers know (their decoders: json, protobuf,
flatbuffer, ros1, cdr). The converter reads every message with ``messages.recording`` and writes a new MCAP:

* every image of a message (a 2-D array, or 3-D with 1, 3 or 4 channels, at least 8 x 8 pixels) as a
  ``foxglove.RawImage`` (protobuf, the schema embedded as a FileDescriptorSet) on ``<topic>`` when the
  message has one image (a Frame), ``<topic>/<field>`` when it has several (``separated/specular``,
  ``maps/beckmann_m``); the rest of the message as JSON on ``<topic>/meta``;
* every other message (SessionStart, LightState, SessionEnd, Log, Stats ...) as JSON on ``<topic>``, with a
  JSON Schema titled ``lightstage.<Schema>``; small arrays (light levels) as lists, large ones summarised.

Pixels (:func:`raw_image`): 8-bit mono/RGB/RGBA and 16-bit and float32 mono are written exactly (``mono8``,
``rgb8``, ``rgba8``, ``mono16``, ``32FC1``, little-endian). Foxglove has no 16-bit or float colour encoding,
so those become ``rgb8`` for display: 16-bit RGB keeps its high byte; float RGB is normalised, normals as
``(n + 1) / 2``, everything else sRGB-encoded with its 99.5th percentile at white (NaN black). Each image
channel's metadata says which rule it used; the lossless data stay in the original recording.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from lightstage.nodes.roughness.mapfiles import NORMALS, _srgb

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
    if name in NORMALS:
        v, rule = (rgb + 1) / 2, "(n + 1) / 2"
    else:
        pos = rgb[rgb > 0]
        white = float(np.percentile(pos, 99.5)) if pos.size else 1.0
        v, rule = _srgb(rgb / max(white, 1e-12)), f"sRGB of value / {white:.6g}"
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


def _file_descriptor_set(descriptor) -> bytes:
    """The FileDescriptorSet of a protobuf message type and every file it imports (the MCAP schema data)."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    out, seen = FileDescriptorSet(), set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(out.file.add())

    add(descriptor.file)
    return out.SerializeToString()


class FoxgloveWriter:
    """An MCAP file of foxglove.RawImage (protobuf) and JSON channels, one channel per topic."""

    def __init__(self, path: Path):
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
        from mcap.writer import CompressionType, Writer

        self.RawImage = RawImage
        self._file = open(path, "wb")
        self.writer = Writer(self._file, compression=CompressionType.LZ4, enable_data_crcs=True)
        self.writer.start(profile="", library="lightstage bag convert")
        self.image_schema = self.writer.register_schema("foxglove.RawImage", "protobuf",
                                                        _file_descriptor_set(RawImage.DESCRIPTOR))
        self.json_schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts = {"images": 0, "json": 0}

    def _channel(self, topic: str, encoding: str, schema_id: int, metadata: dict | None = None) -> int:
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, encoding, schema_id, metadata or {})
        return self.channels[topic]

    def image(self, topic: str, name: str, arr: np.ndarray, stamp_ns: int, frame_id: str, log_time: int) -> str:
        encoding, step, data, rule = raw_image(name, arr)
        msg = self.RawImage(frame_id=frame_id, width=arr.shape[1], height=arr.shape[0], encoding=encoding,
                            step=step, data=data)
        msg.timestamp.FromNanoseconds(int(stamp_ns))
        cid = self._channel(topic, "protobuf", self.image_schema, {"lightstage_pixels": rule})
        self.writer.add_message(cid, log_time, msg.SerializeToString(), log_time)
        self.counts["images"] += 1
        return rule

    def json(self, topic: str, schema: str, body: dict, log_time: int) -> None:
        if schema not in self.json_schemas:
            doc = {"title": f"lightstage.{schema}", "type": "object",
                   "properties": {k: {} for k in body}}
            self.json_schemas[schema] = self.writer.register_schema(f"lightstage.{schema}", "jsonschema",
                                                                    json.dumps(doc).encode())
        cid = self._channel(topic, "json", self.json_schemas[schema])
        self.writer.add_message(cid, log_time, json.dumps(body, allow_nan=False).encode(), log_time)
        self.counts["json"] += 1

    def close(self) -> None:
        self.writer.finish()
        self._file.close()


def convert_to_foxglove(recording, out: Path, *, progress=None, skip_damaged: bool = False) -> dict:
    """Write ``out`` from ``recording`` (module docstring); returns counts. A damaged recording is refused
    (ValueError naming the damage) unless ``skip_damaged``."""
    from lightstage.messages.recording import RecordingError, open_recording
    from lightstage.messages.wire import DecodeError, decode

    rec = open_recording(recording)
    msgs = list(rec.messages())
    if rec.damage and not skip_damaged:
        raise ValueError(f"the recording is damaged ({len(rec.damage)} part(s): {rec.damage[0]}); "
                         f"`--skip-damaged` converts what it still holds")
    out = Path(out)
    tmp = out.with_name(out.name + ".part")
    w = FoxgloveWriter(tmp)
    unreadable = 0
    try:
        for i, m in enumerate(msgs):
            try:
                msg, _ = decode([m.topic.encode(), *m.payload()])
            except (RecordingError, DecodeError):
                unreadable += 1
                if not skip_damaged:
                    raise ValueError(f"recorded message {m.sequence} on {m.topic} does not decode; "
                                     f"`--skip-damaged` converts the rest") from None
                continue
            images, rest = split_message(msg)
            stamp = getattr(msg, "capture_ns", 0) or m.log_time
            frame_id = str(getattr(msg, "camera", "") or m.topic.split("/")[0])
            for name, arr in images.items():
                topic = m.topic if len(images) == 1 and name in ("image", "frame") else f"{m.topic}/{name}"
                w.image(topic, name, arr, stamp, frame_id, m.log_time)
            w.json(f"{m.topic}/meta" if images else m.topic, m.schema, rest, m.log_time)
            if progress is not None:
                progress("convert", i + 1, len(msgs))
    except BaseException:
        w.close()
        tmp.unlink(missing_ok=True)
        raise
    w.close()
    tmp.replace(out)
    return {"out": str(out), "messages": len(msgs) - unreadable, "images": w.counts["images"],
            "json": w.counts["json"], "channels": len(w.channels), "unreadable": unreadable,
            "damage": list(rec.damage)}
