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
import os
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
#
# The reader walks the file's records itself (over an mmap: frames are read
# without a copy) instead of trusting an index: a damaged file is read up to
# its damage and past it. Every chunk's CRC is checked (0 means "not
# computed"); a chunk that fails, cannot be decompressed or does not parse
# is skipped and described in ``Recording.damage``; a record whose length
# runs past what is plausible is skipped by scanning for the next record
# that parses (a chunk, channel, metadata, attachment or data-end record).

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x09, 0x0C, 0x0F
KNOWN_OPCODES = set(range(0x01, 0x11))
RESYNC_OPCODES = (OP_CHUNK, OP_CHANNEL, OP_METADATA, OP_ATTACHMENT, OP_DATA_END)
COMPRESSIONS = ("", "lz4", "zstd")
MAX_UNCOMPRESSED = 1 << 34  # no chunk of ours is bigger (16 GiB): beyond it a size field is damaged


def crc32(data, value: int = 0) -> int:
    """CRC-32 (the zlib / MCAP polynomial), at memory speed (ISA-L)."""
    return _crc32(data, value)


try:
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values, slower
    from zlib import crc32 as _crc32


@dataclass
class Recorded:
    topic: str
    schema: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes | memoryview

    def payload(self) -> list[memoryview]:
        return unpack_frames(self.data)


@dataclass
class Recording:
    """A recording (one file or a split set) opened for reading.

    ``complete``: every file ends with its summary and footer (a killed
    recorder's file does not). ``damage``: what had to be skipped, one line
    each, naming the file and offset; empty for a sound recording.
    """

    files: list[Path]
    complete: bool = True
    channels: dict[str, str] = field(default_factory=dict)  # topic -> schema
    metadata: dict[str, dict] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    damage: list[str] = field(default_factory=list)

    def messages(self, topics=None, on_damage=None) -> Iterator[Recorded]:
        """Messages in log-time order within each file (files in split order).

        Each file is read whole first, every chunk's CRC checked: what is
        damaged is skipped, added to :attr:`damage` and passed to
        ``on_damage(line)``.
        """
        from fnmatch import fnmatchcase

        for path in self.files:
            scan = _scan(path)
            for line in scan.damage:
                if line not in self.damage:
                    self.damage.append(line)
                    if on_damage is not None:
                        on_damage(line)
            for m in sorted(scan.messages, key=lambda m: m[2]):  # stable: file order among equal times
                ch = scan.channels.get(m[0])
                if ch is None:
                    continue
                topic, schema = ch
                if topics is None or any(fnmatchcase(topic, t) for t in topics):
                    yield Recorded(topic, schema, m[2], m[3], m[1], m[4])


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
    """Open a recording: channels, metadata and attachments of every file, from its summary when the file
    is complete and sound, else from a full read (which also finds its damage). RecordingError if a file
    is not a lightstage recording at all."""
    files = expand(paths)
    rec = Recording(files)
    for path in files:
        scan = _summary(path)
        if scan is None:
            scan = _scan(path)
            rec.damage += scan.damage
        rec.complete &= scan.complete
        rec.channels.update({topic: schema for topic, schema in scan.channels.values()})
        rec.metadata.update(scan.metadata)
        rec.attachments.update(scan.attachments)
    return rec


# ---------------------------------------------------------------- record parsing


class _Bad(Exception):
    """A record that does not parse (internal: the scanner turns it into a damage note)."""


def _string(mv, i: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", mv, i)
    end = i + 4 + n
    if end > len(mv):
        raise _Bad("string runs past its record")
    try:
        return bytes(mv[i + 4:end]).decode("utf-8"), end
    except UnicodeDecodeError:
        raise _Bad("string is not UTF-8") from None


def _string_map(mv, i: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", mv, i)
    end = i + 4 + n
    if end > len(mv):
        raise _Bad("map runs past its record")
    out, j = {}, i + 4
    while j < end:
        k, j = _string(mv, j)
        v, j = _string(mv, j)
        out[k] = v
    if j != end:
        raise _Bad("map length disagrees with its entries")
    return out, end


def _channel(body) -> tuple[int, str, str, dict]:
    cid, _schema_id = struct.unpack_from("<HH", body, 0)
    topic, i = _string(body, 4)
    encoding, i = _string(body, i)
    meta, i = _string_map(body, i)
    if i != len(body):
        raise _Bad("channel record has trailing bytes")
    return cid, topic, encoding, meta


def _chunk_records(body, where: str):
    """The records inside a chunk, after its CRC check. Raises _Bad with the reason."""
    if len(body) < 8 + 8 + 8 + 4 + 4:
        raise _Bad("chunk header is truncated")
    _t0, _t1, size, crc = struct.unpack_from("<QQQI", body, 0)
    comp, i = _string(body, 28)
    if comp not in COMPRESSIONS:
        raise _Bad(f"unknown chunk compression {comp[:20]!r}")
    if size > MAX_UNCOMPRESSED:
        raise _Bad(f"chunk claims {size} uncompressed bytes")
    (stored,) = struct.unpack_from("<Q", body, i)
    i += 8
    if i + stored != len(body):
        raise _Bad("chunk's records length disagrees with its record length")
    data = body[i:i + stored]
    if comp == "lz4":
        import lz4.frame
        try:
            data = memoryview(lz4.frame.decompress(bytes(data)))
        except Exception as exc:  # noqa: BLE001 - lz4 raises RuntimeError for damaged frames
            raise _Bad(f"lz4 data does not decompress ({exc})") from None
    elif comp == "zstd":
        import zstandard
        try:
            data = memoryview(zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size))
        except Exception as exc:  # noqa: BLE001
            raise _Bad(f"zstd data does not decompress ({exc})") from None
    if len(data) != size:
        raise _Bad(f"chunk holds {len(data)} bytes, its header says {size}")
    if crc and crc32(data) != crc:
        raise _Bad(f"CRC mismatch (stored {crc:08x}, computed {crc32(data):08x})")
    out, j = [], 0
    while j < len(data):
        if j + 9 > len(data):
            raise _Bad("a record inside the chunk is truncated")
        op, n = data[j], struct.unpack_from("<Q", data, j + 1)[0]
        if j + 9 + n > len(data):
            raise _Bad("a record inside the chunk runs past its end")
        out.append((op, data[j + 9:j + 9 + n]))
        j += 9 + n
    return out


@dataclass
class _Scan:
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)  # id -> (topic, schema)
    messages: list = field(default_factory=list)  # (channel_id, sequence, log_time, publish_time, data)
    metadata: dict[str, dict] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    damage: list[str] = field(default_factory=list)
    complete: bool = False
    chunks: int = 0  # sound chunks read


def _open_map(path: Path):
    import mmap

    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size < len(MAGIC) or fh.read(len(MAGIC)) != MAGIC:
                raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
            return memoryview(mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None


OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_METADATA_INDEX = 0x08, 0x0A, 0x0D


def _summary(path: Path) -> _Scan | None:
    """Channels, metadata and attachments of a complete file through its summary; None if the file has no
    sound summary (then it must be read whole)."""
    mv = _open_map(path)
    end = len(mv)
    foot = end - len(MAGIC) - 29  # footer record: opcode, length 20, summary start, offset start, crc
    out = _Scan(complete=True)
    try:
        if foot < len(MAGIC) or bytes(mv[end - len(MAGIC):]) != MAGIC or mv[foot] != OP_FOOTER:
            return None
        _header_profile(mv, path)
        summary_start, _offsets_start, _crc = struct.unpack_from("<QQI", mv, foot + 9)
        pos = summary_start
        if not len(MAGIC) < pos <= foot:
            return None
        while pos < foot:
            op, n = mv[pos], struct.unpack_from("<Q", mv, pos + 1)[0]
            if pos + 9 + n > foot:
                return None
            body = mv[pos + 9:pos + 9 + n]
            if op == OP_CHANNEL:
                _take(op, body, out, "")
            elif op in (OP_METADATA_INDEX, OP_ATTACHMENT_INDEX):
                at, length = struct.unpack_from("<QQ", body, 0)
                want = OP_METADATA if op == OP_METADATA_INDEX else OP_ATTACHMENT
                if at + length > summary_start or mv[at] != want or struct.unpack_from("<Q", mv, at + 1)[0] + 9 \
                        != length:
                    return None
                _take(want, mv[at + 9:at + length], out, "")
            pos += 9 + n
    except (_Bad, struct.error, IndexError):
        return None
    return out


def _header_profile(mv, path: Path) -> None:
    """Check the file's first record is a lightstage header (RecordingError if not)."""
    pos = len(MAGIC)
    try:
        op, n = mv[pos], struct.unpack_from("<Q", mv, pos + 1)[0]
        if op != OP_HEADER or pos + 9 + n > len(mv):
            raise RecordingError(f"{path}: not an MCAP file (no header record)")
        profile, _ = _string(mv[pos + 9:pos + 9 + n], 0)
    except (struct.error, IndexError, _Bad):
        raise RecordingError(f"{path}: not an MCAP file (its first record is unreadable)") from None
    if profile != PROFILE:
        raise RecordingError(f"{path}: an MCAP file, but not a lightstage recording (profile {profile!r})")


def _scan(path: Path) -> _Scan:
    """Every record of a file in order, with CRC checks and resynchronisation (see above)."""
    mv = _open_map(path)
    _header_profile(mv, path)
    out = _Scan()
    end = len(mv)
    pos = len(MAGIC) + 9 + struct.unpack_from("<Q", mv, len(MAGIC) + 1)[0]
    while pos < end:
        if pos + 9 > end:
            break  # a truncated tail (a killed recorder)
        op, n = mv[pos], struct.unpack_from("<Q", mv, pos + 1)[0]
        if op == OP_FOOTER and end - (pos + 9 + n) == len(MAGIC) and bytes(mv[end - len(MAGIC):]) == MAGIC:
            out.complete = True
            break
        plausible = pos + 9 + n <= end and (op in KNOWN_OPCODES or op >= PADDING_OPCODE)
        if plausible:
            body = mv[pos + 9:pos + 9 + n]
            try:
                _take(op, body, out, f"{path} @{pos}")
                pos += 9 + n
                continue
            except _Bad as exc:
                if op == OP_CHUNK:  # its length was sound: skip exactly this chunk
                    out.damage.append(f"{path} @{pos}: chunk skipped: {exc}")
                    pos += 9 + n
                    continue
                reason = str(exc)
            except struct.error:
                reason = "record is truncated"
        else:
            reason = (f"record length {n} runs past the end of the file" if pos + 9 + n > end
                      else f"unknown record opcode 0x{op:02x}")
        nxt = _resync(mv, pos + 1)
        if nxt is None:
            if pos + 9 + n > end and op in KNOWN_OPCODES:
                break  # nothing sound after it: the file was cut short here
            out.damage.append(f"{path} @{pos}: {end - pos} unreadable bytes at the end ({reason})")
            break
        out.damage.append(f"{path} @{pos}: {nxt - pos} bytes skipped ({reason})")
        pos = nxt
    return out


def _take(op: int, body, out: _Scan, where: str) -> None:
    """One top-level record into the scan. Raises _Bad for a record that does not parse."""
    if op == OP_CHUNK:
        part = _Scan()  # a chunk counts whole or not at all
        for inner_op, inner in _chunk_records(body, where):
            _take(inner_op, inner, part, where)
        out.channels.update(part.channels)
        out.messages += part.messages
        out.chunks += 1
    elif op == OP_CHANNEL:
        cid, topic, _enc, meta = _channel(body)
        out.channels[cid] = (topic, meta.get(SCHEMA_KEY, ""))
    elif op == OP_MESSAGE:
        if len(body) < 22:
            raise _Bad("message record is truncated")
        cid, seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        out.messages.append((cid, seq, log_time, publish_time, body[22:]))
    elif op == OP_METADATA:
        name, i = _string(body, 0)
        meta, i = _string_map(body, i)
        out.metadata[name] = meta
    elif op == OP_ATTACHMENT:
        _log, _create = struct.unpack_from("<QQ", body, 0)
        name, i = _string(body, 16)
        _media, i = _string(body, i)
        (n,) = struct.unpack_from("<Q", body, i)
        data = body[i + 8:i + 8 + n]
        if len(data) != n or i + 8 + n + 4 != len(body):
            raise _Bad("attachment length disagrees with its record")
        (crc,) = struct.unpack_from("<I", body, i + 8 + n)
        if crc and crc32(body[:i + 8 + n]) != crc:  # the CRC covers every field before it
            raise _Bad(f"attachment {name!r}: CRC mismatch")
        out.attachments[name] = bytes(data)
    # everything else (schemas, indexes, statistics, data end, padding) carries nothing a reader needs


def _resync(mv, start: int) -> int | None:
    """The offset of the next record at or after ``start`` that parses whole, or None."""
    end = len(mv)
    pos = start
    while pos + 9 <= end:
        hits = [i for i in (_find(mv, op, pos) for op in RESYNC_OPCODES) if i is not None]
        if not hits:
            return None
        pos = min(hits)
        op, n = mv[pos], struct.unpack_from("<Q", mv, pos + 1)[0] if pos + 9 <= end else 0
        if pos + 9 + n <= end:
            try:
                _take(op, mv[pos + 9:pos + 9 + n], _Scan(), "")
                return pos
            except (_Bad, struct.error, RecordingError):
                pass
        pos += 1
    return None


def _find(mv, op: int, start: int) -> int | None:
    i = mv.obj.find(bytes([op]), start) if hasattr(mv.obj, "find") else bytes(mv).find(bytes([op]), start)
    return None if i < 0 else i


def recover(src: Path, dst: Path, *, compression: str = "lz4") -> dict:
    """Rewrite a recording cut short or damaged as a complete, indexed file.

    Keeps every message of every sound chunk, every channel, metadata and
    attachment record that can be read, skipping damage as the reader does
    (counted in ``damaged``, described in ``damage``). Returns counts.
    """
    from mcap.writer import CompressionType, Writer

    scan = _scan(Path(src))
    counts = {"chunks": scan.chunks, "messages": 0, "metadata": 0, "attachments": 0, "channels": 0,
              "damaged": len(scan.damage),
              "damage": list(scan.damage)}
    out_ids: dict[int, int] = {}
    with open(dst, "wb") as fh:
        w = Writer(fh, compression={"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD,
                                    "none": CompressionType.NONE}[compression])
        w.start(profile=PROFILE, library="lightstage bag recover (mcap-python)")
        for cid, seq, log_time, publish_time, data in scan.messages:
            if cid not in scan.channels:
                continue
            if cid not in out_ids:
                topic, schema = scan.channels[cid]
                out_ids[cid] = w.register_channel(topic, ENCODING, 0, {SCHEMA_KEY: schema})
                counts["channels"] += 1
            w.add_message(out_ids[cid], log_time=log_time, data=bytes(data), publish_time=publish_time, sequence=seq)
            counts["messages"] += 1
        for name, meta in scan.metadata.items():
            w.add_metadata(name, meta)
            counts["metadata"] += 1
        for name, data in scan.attachments.items():
            w.add_attachment(0, 0, name, "application/octet-stream", data)
            counts["attachments"] += 1
        w.finish()
    return counts
