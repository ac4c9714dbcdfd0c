"""A recording as Foxglove and Lichtblick display it (``lightstage bag convert REC --to foxglove OUT``).

The recorder writes msgpack channels with no schema those viewers know (their decoders: json, protobuf,
flatbuffer, ros1, cdr). The converter reads every message with ``messages.recording`` and writes a new MCAP:

* every image of a message (a 2-D array, or 3-D with 1, 3 or 4 channels, at least 8 x 8 pixels) as a
  ``foxglove.RawImage`` (protobuf, the schema embedded as a FileDescriptorSet) on ``<topic>`` when the
  message has one image (a Frame), ``<topic>/<field>`` when it has several (``separated/specular``,
  ``maps/beckmann_m``); the rest of the message as JSON on ``<topic>/meta``;
* every other message (SessionStart, LightState, SessionEnd, Log, Stats ...) as JSON on ``<topic>``, with a
  JSON Schema titled ``lightstage.<Schema>``; small arrays (light levels) as lists, large ones summarised.

Pixels follow ``messages/foxglove.py`` (exact where Foxglove has an encoding for them, else ``rgb8`` for
display); each image channel's metadata says which rule it used; the lossless data stay in the original
recording.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lightstage.messages.foxglove import image_topic, json_schema, json_topic, raw_image, split_message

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
            self.json_schemas[schema] = self.writer.register_schema(
                f"lightstage.{schema}", "jsonschema", json.dumps(json_schema(schema, body)).encode())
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
                w.image(image_topic(m.topic, name, len(images)), name, arr, stamp, frame_id, m.log_time)
            w.json(json_topic(m.topic, bool(images)), m.schema, rest, m.log_time)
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
