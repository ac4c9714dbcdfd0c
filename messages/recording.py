"""The recording format: what a program must know to read a lightstage recording (``messages/RECORDING.md``).

A recording is one MCAP file, or a split set ``<stem>.mcap``,
``<stem>-001.mcap``, ... (profile ``lightstage``):

* one **channel** per topic, ``message_encoding = "msgpack"``, no schema;
  channel metadata ``lightstage_schema`` and ``lightstage_version`` name the
  wire schema (``messages/README.md``);
* each **message**'s data is a msgpack array of ``bin`` values,
  ``[header, buffer_0, buffer_1, ...]``: the multipart message exactly as it
  was received, without its topic frame (the channel has the topic). Replay
  sends these bytes back out unchanged. ``log_time`` is the header's
  ``capture_ns`` (``publish_ns`` if that is 0), ``publish_time`` its
  ``publish_ns``, ``sequence`` the publisher's ``seq`` (modulo 2**32);
* **metadata** ``lightstage``: software version, host and start time;
  ``session:<id>``: layout hash, pattern set, cameras and calibration of each
  session; ``recorder_stats``: per-topic counts and drops (sequence gaps),
  written at every split and at the end;
* **attachments** ``launch.json`` (the graph as run: launch file, overrides,
  every node's resolved parameters, topics) and ``launch.yaml`` (the launch
  file's text), when the recorder runs inside a launched graph;
* **padding records**, opcode ``0x80`` (the specification's application
  range), may stand between any two records: a writer uses them to align its
  writes (``nodes/recorder/writer.py``); readers skip them, as MCAP readers
  skip every record they do not know.

Files are chunked; a file cut short (a killed recorder) has every complete
chunk readable: :func:`open_recording` falls back to a sequential read and
:func:`recover` rewrites such a file as a complete, indexed one.
"""

from __future__ import annotations

import glob
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

PROFILE = "lightstage"
ENCODING = "msgpack"
PADDING_OPCODE = 0x80  # application range: MCAP readers skip it
SCHEMA_KEY = "lightstage_schema"  # channel metadata: the wire schema of the channel's messages
VERSION_KEY = "lightstage_version"


class RecordingError(ValueError):
    """A file that is not a readable lightstage recording (message says why)."""


# ---------------------------------------------------------------- message payloads


def frame_parts(frames) -> list:
    """The message data of ``[header, *buffers]`` as a list of buffers to write in order, not joined:
    a msgpack array 32 header, then per frame a bin 32 header and the frame itself (no copy)."""
    parts = [b"\xdd" + struct.pack(">I", len(frames))]
    for f in frames:
        mv = memoryview(f).cast("B")
        parts.append(b"\xc6" + struct.pack(">I", len(mv)))
        parts.append(mv)
    return parts


def pack_frames(frames) -> bytes:
    """msgpack array of bin: ``[header, *buffers]`` (bytes-likes) -> bytes, one copy."""
    return b"".join(frame_parts(frames))


def unpack_frames(data) -> list[memoryview]:
    """Inverse of :func:`pack_frames`, as views into ``data`` (no copy). Accepts any msgpack
    array of bin (8/16/32-bit length forms)."""
    mv = memoryview(data).cast("B")
    try:
        tag = mv[0]
        if 0x90 <= tag <= 0x9F:
            n, i = tag & 0x0F, 1
        elif tag == 0xDC:
            n, i = struct.unpack_from(">H", mv, 1)[0], 3
        elif tag == 0xDD:
            n, i = struct.unpack_from(">I", mv, 1)[0], 5
        else:
            raise RecordingError(f"message data is not a msgpack array (tag 0x{tag:02x})")
        out = []
        for _ in range(n):
            tag = mv[i]
            if tag == 0xC4:
                ln, i = mv[i + 1], i + 2
            elif tag == 0xC5:
                ln, i = struct.unpack_from(">H", mv, i + 1)[0], i + 3
            elif tag == 0xC6:
                ln, i = struct.unpack_from(">I", mv, i + 1)[0], i + 5
            else:
                raise RecordingError(f"message frame is not msgpack bin (tag 0x{tag:02x})")
            if i + ln > len(mv):
                raise RecordingError("message data is truncated")
            out.append(mv[i:i + ln])
            i += ln
    except (IndexError, struct.error):
        raise RecordingError("message data is truncated") from None
    return out



# ---------------------------------------------------------------- reading
@dataclass
class Recorded:
    topic: str
    schema: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes

    def payload(self) -> list[memoryview]:
        return unpack_frames(self.data)


@dataclass
class Recording:
    """A recording (one file or a split set) opened for reading."""

    files: list[Path]
    complete: bool = True  # False when a file had no summary (a killed recorder) and was read sequentially
    channels: dict[str, str] = field(default_factory=dict)  # topic -> schema
    metadata: dict[str, dict] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)

    def messages(self, topics=None) -> Iterator[Recorded]:
        """Messages in log-time order within each file (files in split order)."""
        from fnmatch import fnmatchcase

        for path in self.files:
            for rec in _iter_file(path, self):
                if topics is None or any(fnmatchcase(rec.topic, t) for t in topics):
                    yield rec


def expand(paths) -> list[Path]:
    """Files of a recording: paths, globs, or a split set's first file (its siblings follow)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: list[Path] = []
    for p in paths:
        hits = sorted(glob.glob(str(p))) if any(c in str(p) for c in "*?[") else [str(p)]
        for h in hits:
            path = Path(h)
            if not path.exists():
                raise RecordingError(f"{path}: no such recording")
            out.append(path)
            stem = path.name[:-5] if path.name.endswith(".mcap") else path.name
            siblings = sorted(path.parent.glob(f"{stem}-[0-9][0-9][0-9].mcap"))
            out.extend(s for s in siblings if s not in out)
    if not out:
        raise RecordingError(f"no recording matches {paths}")
    return out


def open_recording(paths) -> Recording:
    files = expand(paths)
    rec = Recording(files)
    for path in files:
        _scan_file(path, rec)
    return rec


def _scan_file(path: Path, rec: Recording) -> None:
    """Channels, metadata and attachments of a file (summary if present, else a sequential scan)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        try:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            for ch in summary.channels.values():
                rec.channels[ch.topic] = ch.metadata.get(SCHEMA_KEY, "")
            for m in reader.iter_metadata():
                rec.metadata[m.name] = dict(m.metadata)
            for a in reader.iter_attachments():
                rec.attachments[a.name] = a.data
            return
        except Exception:  # noqa: BLE001 - a truncated file: fall back to a sequential scan
            rec.complete = False
    for record in _stream(path):
        _note(record, rec)


def _note(record, rec: Recording) -> None:
    from mcap.records import Attachment, Channel, Metadata

    if isinstance(record, Channel):
        rec.channels[record.topic] = record.metadata.get(SCHEMA_KEY, "")
    elif isinstance(record, Metadata):
        rec.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Attachment):
        rec.attachments[record.name] = record.data


def _stream(path: Path, emit_chunks: bool = False):
    """Every record of a file in order, stopping quietly at a truncated end."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh, emit_chunks=emit_chunks).records:
                yield record
        except (McapError, EOFError, ValueError, struct.error):
            return


def _iter_file(path: Path, rec: Recording) -> Iterator[Recorded]:
    from mcap.reader import make_reader
    from mcap.records import Channel, Message

    with open(path, "rb") as fh:
        try:
            reader = make_reader(fh)
            if reader.get_summary() is not None:
                for schema, ch, m in reader.iter_messages(log_time_order=True):
                    yield Recorded(ch.topic, ch.metadata.get(SCHEMA_KEY, ""), m.log_time, m.publish_time,
                                   m.sequence, m.data)
                return
        except Exception:  # noqa: BLE001 - no summary: read in file order below
            pass
    channels: dict[int, Channel] = {}
    for record in _stream(path):
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in channels:
            ch = channels[record.channel_id]
            yield Recorded(ch.topic, ch.metadata.get(SCHEMA_KEY, ""), record.log_time,
                           record.publish_time, record.sequence, record.data)


def recover(src: Path, dst: Path, *, compression: str = "lz4") -> dict:
    """Rewrite a recording cut short (killed recorder) as a complete, indexed file.

    Keeps every message of every complete chunk, every channel, metadata and
    attachment record that made it to disk. Returns counts.
    """
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata
    from mcap.stream_reader import breakup_chunk
    from mcap.writer import CompressionType, Writer

    counts = {"chunks": 0, "messages": 0, "metadata": 0, "attachments": 0, "channels": 0}
    channels: dict[int, Channel] = {}
    out_ids: dict[int, int] = {}
    with open(dst, "wb") as fh:
        w = Writer(fh, compression={"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD,
                                    "none": CompressionType.NONE}[compression])
        w.start(profile=PROFILE, library="lightstage bag recover (mcap-python)")

        def message(m: Message):
            ch = channels.get(m.channel_id)
            if ch is None:
                return
            if m.channel_id not in out_ids:
                out_ids[m.channel_id] = w.register_channel(ch.topic, ch.message_encoding, 0, dict(ch.metadata))
                counts["channels"] += 1
            w.add_message(out_ids[m.channel_id], log_time=m.log_time, data=m.data, publish_time=m.publish_time,
                          sequence=m.sequence)
            counts["messages"] += 1

        for record in _stream(src, emit_chunks=True):
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception:  # noqa: BLE001 - a damaged chunk is not a complete one
                    continue
                counts["chunks"] += 1
                for r in inner:
                    if isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        message(r)
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                message(record)
            elif isinstance(record, Metadata):
                w.add_metadata(record.name, dict(record.metadata))
                counts["metadata"] += 1
            elif isinstance(record, Attachment):
                w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
                counts["attachments"] += 1
        w.finish()
    return counts
