"""The recorder's writer: MCAP files in the format of :mod:`messages.recording`, at the disk's speed.

Small messages share chunks of ``chunk_size`` bytes, compressed (``lz4``,
``zstd`` or none); a message of ``chunk_size`` or more (a frame) gets a
chunk of its own, written with ``os.writev`` straight from the received
buffers, and is compressed only with ``compress_large`` (noisy 16-bit
photographs shrink ~5 % with lz4 and ~27 % with zstd, at a large cost in
throughput: ``python -m tools.bench.recorder`` measures it). Every chunk
goes to the operating system as soon as it is complete, so a killed
recorder leaves every complete chunk readable.

**Direct I/O** (``io="direct"``, the recorder's default where the file
system allows it): the file is written with ``O_DIRECT``, past the page
cache, so a recording runs at the disk's speed rather than at the speed of
kernel write-back, and the memory a long capture streams through is not
left dirty in the cache. ``O_DIRECT`` needs every write to start and end on
a 4 KiB boundary of the file and of memory. The writer therefore closes
every chunk (and every metadata or attachment record) with a **padding
record** (:data:`messages.recording.PADDING_OPCODE`, content: zero bytes)
that ends on a 4 KiB file offset, and puts one in front of each large chunk
so that the frame's pixels fall at a file offset congruent to their address
in the received buffer: they then go from the socket's buffer to the disk
with no copy; only the few KiB around them pass through an aligned staging
buffer. The end of the file (summary, footer) is written without
``O_DIRECT``, so the file ends exactly at its magic. ``io="buffered"``
writes no padding records, for tools that reject records outside the
specification's own opcodes.
"""

from __future__ import annotations

import errno
import fcntl
import json
import mmap
import os
import struct
import time
from pathlib import Path

from lightstage.messages.recording import ENCODING, PADDING_OPCODE, PROFILE, SCHEMA_KEY, VERSION_KEY, crc32, frame_parts

MAGIC = b"\x89MCAP0\r\n"
ALIGN = 4096  # O_DIRECT alignment of file offsets, lengths and memory (the largest common block size)
ZERO_COPY_MIN = 64 << 10  # buffers this large go to the disk straight from where they lie


def padding_record(size: int) -> bytes:
    """A record of ``size`` bytes (>= 9: opcode and length) that readers skip."""
    return bytes([PADDING_OPCODE]) + struct.pack("<Q", size - 9) + bytes(size - 9)


def padding_size(pos: int, residue: int) -> int:
    """The smallest padding record size p (0, or >= 9) with ``(pos + p) % ALIGN == residue``."""
    p = (residue - pos) % ALIGN
    return p + ALIGN if 0 < p < 9 else p


def buffer_address(buf) -> int:
    import numpy as np
    return np.frombuffer(buf, np.uint8).ctypes.data if len(buf) else 0


class BufferedFile:
    """A file written through the page cache: each write goes to the OS at once."""

    direct = False

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self.position = 0

    def write(self, parts) -> None:
        _writev_all(self.fd, parts)
        self.position += sum(memoryview(p).nbytes for p in parts)

    def commit(self) -> None:
        """Everything written so far is with the OS already."""

    def end(self) -> None:
        """The file's last bytes are written."""

    def close(self) -> None:
        os.close(self.fd)


class DirectFile:
    """A file written with ``O_DIRECT`` (see the module docs).

    Bytes are staged in a page-aligned buffer and written in multiples of
    :data:`ALIGN`; a large buffer whose file offset and memory address agree
    modulo :data:`ALIGN` is written from its own memory. :meth:`commit`
    writes out what is staged, which must then end on an aligned offset (the
    writer pads to it). Raises ``OSError`` at open where the file system
    refuses ``O_DIRECT``; a file system that takes the flag but refuses a
    write (``EINVAL``) gets the rest of the file through the page cache, and
    :attr:`direct` turns false.
    """

    def __init__(self, path: Path, stage_bytes: int = 8 << 20):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC | os.O_DIRECT, 0o644)
        self.direct = True
        self.stage = mmap.mmap(-1, stage_bytes)  # page-aligned
        self.view = memoryview(self.stage)
        self.staged = 0
        self.written = 0  # file offset of the stage's start: always aligned
        self.zero_copy_bytes = 0

    @property
    def position(self) -> int:
        return self.written + self.staged

    def write(self, parts) -> None:
        if not self.direct:
            self._flush()
            _writev_all(self.fd, parts)
            self.written += sum(memoryview(p).nbytes for p in parts)
            return
        for part in parts:
            mv = memoryview(part).cast("B")
            if len(mv) >= ZERO_COPY_MIN and (self.position - buffer_address(mv)) % ALIGN == 0:
                lead = -self.position % ALIGN  # after these bytes, file offset and address are both aligned
                self._stage(mv[:lead])
                self._flush()
                body = (len(mv) - lead) // ALIGN * ALIGN
                self._write_out(mv[lead:lead + body])
                self.zero_copy_bytes += body
                self._stage(mv[lead + body:])
            else:
                self._stage(mv)

    def _stage(self, mv) -> None:
        while len(mv):
            room = len(self.stage) - self.staged
            if room == 0:
                self._flush(partial=True)
                continue
            n = min(room, len(mv))
            self.view[self.staged:self.staged + n] = mv[:n]
            self.staged += n
            mv = mv[n:]

    def _flush(self, partial: bool = False) -> None:
        """Write the staged bytes (``partial``: only their aligned prefix, keeping the rest staged)."""
        n = self.staged // ALIGN * ALIGN if partial else self.staged
        if n % ALIGN and self.direct:
            raise AssertionError(f"unaligned direct write of {n} bytes")  # the writer pads: a bug if not
        if n:
            self._write_out(self.view[:n])
            rest = self.staged - n
            self.view[:rest] = self.view[n:self.staged]
            self.staged = rest

    def _write_out(self, mv) -> None:
        done = 0
        while done < len(mv):
            try:
                done += os.write(self.fd, mv[done:])
            except OSError as exc:
                if exc.errno != errno.EINVAL or not self.direct:
                    raise
                self._stop_direct()  # took O_DIRECT at open, refuses it now: the page cache, then
        self.written += len(mv)

    def _stop_direct(self) -> None:
        flags = fcntl.fcntl(self.fd, fcntl.F_GETFL)
        fcntl.fcntl(self.fd, fcntl.F_SETFL, flags & ~os.O_DIRECT)
        self.direct = False

    def commit(self) -> None:
        self._flush()

    def end(self) -> None:
        """The file's last bytes are written: the unaligned end goes through the page cache."""
        self._stop_direct()
        self._flush()

    def close(self) -> None:
        """Close; what was staged and not committed is dropped, as a killed process would."""
        os.close(self.fd)
        self.view.release()
        self.stage.close()


def open_file(path: Path, io: str):
    """``io``: "direct" (O_DIRECT, falling back to buffered where the file system refuses it) or "buffered"."""
    if io == "direct":
        try:
            return DirectFile(path)
        except OSError:  # tmpfs and some network file systems: EINVAL
            pass
    return BufferedFile(path)


def _writev_all(fd: int, parts) -> None:
    parts = [memoryview(p).cast("B") for p in parts]
    while parts:
        n = os.writev(fd, parts)
        while parts and n >= len(parts[0]):
            n -= len(parts[0])
            parts.pop(0)
        if n:
            parts[0] = parts[0][n:]


def _record_bytes(record) -> bytes:
    from mcap.data_stream import RecordBuilder
    b = RecordBuilder()
    record.write(b)
    return b.end()


class StreamingWriter:
    """An MCAP writer for large messages: no copy of their data on the way to the file.

    Built on the ``mcap`` library's record classes for every small record;
    the chunk and message headers of large messages are packed here and go
    out with their buffers, unjoined: ``os.writev`` through the page cache
    (``io="buffered"``), or :class:`DirectFile` (``io="direct"``, the
    default; buffered where the file system refuses ``O_DIRECT``). Summary
    section as the spec and the library write it (channels, statistics,
    chunk, attachment and metadata indexes, summary offsets).
    """

    def __init__(self, path: Path, *, compression: str = "lz4", chunk_size: int = 4 << 20,
                 compress_large: bool = False, io: str = "direct", library: str = "lightstage recorder"):
        from mcap.records import Header, Statistics

        self.file = open_file(path, io)
        self.closed = False
        self.compression = compression
        self.chunk_size = chunk_size
        self.compress_large = compress_large
        self.channels: dict[int, object] = {}
        self.chunk_indexes: list = []
        self.metadata_indexes: list = []
        self.attachment_indexes: list = []
        self.stats = Statistics(message_count=0, schema_count=0, channel_count=0, attachment_count=0,
                                metadata_count=0, chunk_count=0, message_start_time=0, message_end_time=0,
                                channel_message_counts={})
        self._small = bytearray()
        self._small_index: dict[int, list] = {}
        self._small_times = [0, 0]
        self._small_count = 0
        self.committed = 0  # messages in chunks handed to the OS (what a reader will find)
        self._write([MAGIC, _record_bytes(Header(PROFILE, library))])
        self._commit()

    # low level
    @property
    def pos(self) -> int:
        return self.file.position

    @property
    def fd(self) -> int:
        return self.file.fd

    def _write(self, parts) -> None:
        self.file.write(parts)

    def _pad(self, residue: int) -> None:
        """Direct I/O: a padding record so that the next byte lands at offset ``residue`` mod ALIGN."""
        if self.file.direct:
            size = padding_size(self.pos, residue % ALIGN)
            if size:
                self._write([padding_record(size)])

    def _commit(self) -> None:
        """A record group is complete: hand it to the OS (a killed recorder keeps it)."""
        self._pad(0)
        self.file.commit()

    def _compress(self, data) -> tuple[str, bytes]:
        if self.compression == "lz4":
            import lz4.frame
            return "lz4", lz4.frame.compress(bytes(data))
        if self.compression == "zstd":
            import zstandard
            return "zstd", zstandard.ZstdCompressor().compress(bytes(data))
        return "", data

    # records
    def register_channel(self, topic: str, encoding: str, metadata: dict) -> int:
        from mcap.records import Channel
        cid = len(self.channels) + 1
        ch = Channel(id=cid, schema_id=0, topic=topic, message_encoding=encoding, metadata=dict(metadata))
        self.channels[cid] = ch
        self.stats.channel_count += 1
        self._write([_record_bytes(ch)])  # channels may stand anywhere in the data section
        return cid

    def _note_message(self, cid: int, log_time: int) -> None:
        st = self.stats
        st.message_start_time = log_time if st.message_count == 0 else min(st.message_start_time, log_time)
        st.message_end_time = max(st.message_end_time, log_time)
        st.message_count += 1
        st.channel_message_counts[cid] = st.channel_message_counts.get(cid, 0) + 1

    def add_message(self, cid: int, log_time: int, publish_time: int, sequence: int, parts: list) -> None:
        """``parts``: the message data as a list of buffers (written in order, not joined)."""
        size = sum(len(memoryview(p).cast("B")) for p in parts)
        self._note_message(cid, log_time)
        head = struct.pack("<BQHIQQ", 0x05, 2 + 4 + 8 + 8 + size, cid, sequence & 0xFFFFFFFF, log_time, publish_time)
        if size + len(head) < self.chunk_size:
            if not self._small:
                self._small_times = [log_time, log_time]
            t = self._small_times
            t[0], t[1] = min(t[0], log_time), max(t[1], log_time)
            self._small_index.setdefault(cid, []).append((log_time, len(self._small)))
            self._small_count += 1
            self._small += head
            for p in parts:
                self._small += p
            if len(self._small) >= self.chunk_size:
                self.flush_small()
            return
        self.flush_small()
        records = [head, *parts]
        crc = 0
        for p in records:  # readers check it: a flipped bit in a frame is found, not replayed
            crc = crc32(p, crc)
        if self.compress_large and self.compression != "none":
            comp, data = self._compress(b"".join(records))
            records = [data]
        else:
            comp = ""
        self._chunk(records, len(head) + size, log_time, log_time, {cid: [(log_time, 0)]}, comp, crc=crc)
        self.committed += 1

    def flush_small(self) -> None:
        if not self._small:
            return
        data = bytes(self._small)
        crc = crc32(data)
        comp, payload = self._compress(data)
        self._chunk([payload], len(data), *self._small_times, self._small_index, comp, crc=crc)
        self.committed += self._small_count
        self._small = bytearray()
        self._small_index = {}
        self._small_count = 0

    def _chunk(self, payload: list, uncompressed: int, t0: int, t1: int, index: dict, comp: str, crc: int) -> None:
        from mcap.records import ChunkIndex, MessageIndex
        stored = sum(len(memoryview(p).cast("B")) for p in payload)
        comp_b = comp.encode()
        content = 8 + 8 + 8 + 4 + 4 + len(comp_b) + 8 + stored
        head = struct.pack("<BQQQQI", 0x06, content, t0, t1, uncompressed, crc) + struct.pack("<I", len(comp_b)) \
            + comp_b + struct.pack("<Q", stored)
        if self.file.direct:  # the largest buffer (the pixels) at an offset matching its address: no copy
            sizes = [memoryview(p).nbytes for p in payload]
            big = sizes.index(max(sizes))
            if sizes[big] >= ZERO_COPY_MIN:
                self._pad(buffer_address(memoryview(payload[big]).cast("B")) - len(head) - sum(sizes[:big]))
        start = self.pos
        self._write([head, *payload])
        chunk_length = self.pos - start
        offsets = {}
        idx_parts = []
        idx_start = self.pos
        for cid, recs in index.items():
            offsets[cid] = idx_start + sum(len(p) for p in idx_parts)
            idx_parts.append(_record_bytes(MessageIndex(channel_id=cid, records=recs)))
        self._write(idx_parts)
        self.chunk_indexes.append(ChunkIndex(message_start_time=t0, message_end_time=t1, chunk_start_offset=start,
                                             chunk_length=chunk_length, message_index_offsets=offsets,
                                             message_index_length=self.pos - idx_start, compression=comp,
                                             compressed_size=stored, uncompressed_size=uncompressed))
        self.stats.chunk_count += 1
        self._commit()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex
        self.flush_small()
        rec = _record_bytes(Metadata(name=name, metadata={k: str(v) for k, v in data.items()}))
        self.metadata_indexes.append(MetadataIndex(offset=self.pos, length=len(rec), name=name))
        self._write([rec])
        self.stats.metadata_count += 1
        self._commit()

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        from mcap.records import Attachment, AttachmentIndex
        self.flush_small()
        rec = _record_bytes(Attachment(create_time=log_time, log_time=log_time, name=name, media_type=media_type,
                                       data=data))
        self.attachment_indexes.append(AttachmentIndex(offset=self.pos, length=len(rec), log_time=log_time,
                                                       create_time=log_time, data_size=len(data), name=name,
                                                       media_type=media_type))
        self._write([rec])
        self.stats.attachment_count += 1
        self._commit()

    def finish(self) -> None:
        from mcap.records import DataEnd, Footer, SummaryOffset
        from mcap.opcode import Opcode
        self.flush_small()
        self._write([_record_bytes(DataEnd(data_section_crc=0))])
        summary_start = self.pos
        groups = [(Opcode.CHANNEL, list(self.channels.values())), (Opcode.STATISTICS, [self.stats]),
                  (Opcode.CHUNK_INDEX, self.chunk_indexes), (Opcode.ATTACHMENT_INDEX, self.attachment_indexes),
                  (Opcode.METADATA_INDEX, self.metadata_indexes)]
        offsets = []
        for opcode, records in groups:
            if not records:
                continue
            start = self.pos
            self._write([_record_bytes(r) for r in records])
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start, group_length=self.pos - start))
        summary_offset_start = self.pos
        self._write([_record_bytes(o) for o in offsets])
        self._write([_record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                          summary_crc=0)), MAGIC])
        self.file.end()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.file.close()


def unused_stem(stem: Path) -> Path:
    """``stem``, or ``stem.1``, ``stem.2`` ... whichever names no file yet: a recorder started again (a respawn,
    a host that joined again) with the same name must not truncate what the earlier one recorded."""
    stem = Path(stem)
    candidate, k = stem, 0
    while candidate.with_name(candidate.name + ".mcap").exists():  # a split set's first file always is there
        k += 1
        candidate = stem.with_name(f"{stem.name}.{k}")
    return candidate


class RecordingWriter:
    """One recording, possibly split across files ``<stem>.mcap``, ``<stem>-001.mcap``, ...

    Not thread-safe: the recorder's writer thread owns it.
    """

    def __init__(self, stem: Path, *, compression: str = "lz4", chunk_size: int = 4 << 20,
                 compress_large: bool = False, split_bytes: int = 0, split_seconds: float = 0.0, fsync: bool = False,
                 metadata: dict[str, dict] | None = None, attachments: dict[str, tuple[str, bytes]] | None = None,
                 stats=None, io: str = "direct"):
        self.stem = Path(stem)
        self.io = io
        self.compression = compression
        self.compress_large = compress_large
        self.chunk_size = chunk_size
        self.split_bytes = split_bytes
        self.split_seconds = split_seconds
        self.fsync = fsync
        self.metadata = dict(metadata or {})  # written into every file of the split set
        self.attachments = dict(attachments or {})
        self.stats = stats  # callable -> dict, written as metadata into every file it closes
        self.files: list[Path] = []
        self.messages = 0
        self._committed_before = 0  # in the files of the set already closed
        self.bytes_in = 0
        self._writer: StreamingWriter | None = None
        self._channels: dict[str, int] = {}
        self._opened_at = 0.0
        self._open_next()

    def _open_next(self) -> None:
        index = len(self.files)
        path = self.stem.with_name(self.stem.name + (f"-{index:03d}" if index else "") + ".mcap")
        self._writer = StreamingWriter(path, compression=self.compression, chunk_size=self.chunk_size,
                                       compress_large=self.compress_large, io=self.io)
        self._channels = {}
        self._opened_at = time.monotonic()
        self.files.append(path)
        now = time.time_ns()
        for name, (media, data) in self.attachments.items():
            self._writer.add_attachment(name, media, data, now)
        for name, data in self.metadata.items():
            self._writer.add_metadata(name, data)
        self._sync()

    def _channel(self, topic: str, schema: str, version: int) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic, ENCODING, {SCHEMA_KEY: schema, VERSION_KEY: str(version)})
            self._channels[topic] = cid
        return cid

    def add(self, topic: str, header: dict, payload: list) -> None:
        """Store one message: ``payload`` is ``[header_bytes, *buffers]`` exactly as received."""
        if self._should_split():
            self.split()
        cid = self._channel(topic, header["schema"], header["version"])
        before = self._writer.pos
        parts = frame_parts(payload)
        self._writer.add_message(cid, header["capture_ns"] or header["publish_ns"], header["publish_ns"],
                                 header["seq"], parts)
        self.messages += 1
        self.bytes_in += sum(len(memoryview(p).cast("B")) for p in parts)
        if self._writer.pos != before:  # a chunk went out: make it durable up to here
            self._sync()

    def add_metadata(self, name: str, data: dict[str, str], *, every_file: bool = False) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        if every_file:
            self.metadata[name] = data
        self._sync()

    def _should_split(self) -> bool:
        if self.split_bytes and self._writer.pos >= self.split_bytes:
            return True
        return bool(self.split_seconds) and time.monotonic() - self._opened_at >= self.split_seconds

    def split(self) -> None:
        self._finish()
        self._committed_before += self._writer.committed
        self._open_next()

    @property
    def committed(self) -> int:
        """Messages in chunks handed to the OS, over every file of the set."""
        return self._committed_before + (self._writer.committed if self._writer else 0)

    def _sync(self) -> None:
        if self.fsync:
            os.fsync(self._writer.fd)  # every committed write is already with the OS

    def _finish(self) -> None:
        if self.stats is not None:
            self._writer.add_metadata("recorder_stats", {k: json.dumps(v) for k, v in self.stats().items()})
        self._writer.finish()
        self._sync()
        self._writer.close()

    def close(self) -> None:
        if self._writer is not None and not self._writer.closed:
            self._finish()

    @property
    def position(self) -> int:
        return self._writer.pos if self._writer else 0

    @property
    def direct(self) -> bool:
        """Whether the current file is written with O_DIRECT (asked for and allowed by the file system)."""
        return bool(self._writer and self._writer.file.direct)


# ---------------------------------------------------------------- reading
