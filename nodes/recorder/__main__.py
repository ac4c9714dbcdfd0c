"""Recorder node process (``python -m nodes.recorder``)."""

from __future__ import annotations

import json
import platform
import threading
import time
from pathlib import Path

from lightstage.messages.names import UnsafeName, inside, path_component
from lightstage.messages.wire import DecodeError, decode
from lightstage.nodes.runtime import CommandError, NodeLogic, main
from .writer import RecordingWriter, unused_stem
from .spec import SPEC


class ByteQueue:
    """A FIFO bounded by total bytes: put blocks while full (back-pressure, never a drop)."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self.items: list = []
        self.bytes = 0
        self.cond = threading.Condition()
        self.closed = False

    def put(self, item, nbytes: int, should_stop) -> bool:
        with self.cond:
            while self.bytes + nbytes > self.max_bytes and self.items and not self.closed:
                if should_stop():
                    return False
                self.cond.wait(0.05)
            self.items.append((item, nbytes))
            self.bytes += nbytes
            self.cond.notify_all()
            return True

    def get(self, timeout: float):
        with self.cond:
            if not self.items:
                self.cond.wait(timeout)
            if not self.items:
                return None
            item, nbytes = self.items.pop(0)
            self.bytes -= nbytes
            self.cond.notify_all()
            return item

    def close(self):
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def drain(self) -> int:
        """Throw away what is queued (the writer cannot take it); returns how many items."""
        with self.cond:
            n = len(self.items)
            self.items.clear()
            self.bytes = 0
            self.cond.notify_all()
            return n


def software() -> str:
    try:
        from importlib.metadata import version
        return version("lightstage")
    except Exception:  # noqa: BLE001
        return "source"


class RecorderNode(NodeLogic):
    """See the package docstring. A recorder that cannot write says so loudly, counts every message it
    could not store, and exits with code 1; ``status`` tells ``lightstage capture`` what it holds."""

    def on_start(self):
        p = self.params
        self.error: str | None = None
        self.written = 0
        self.lost_at_shutdown = 0
        self.lost_write_failed = 0  # received after (or while) the writer failed: not in the file
        self.sessions: dict[str, int] = {}  # session -> messages of it received
        self.first_receive = self.last_write = 0.0
        self.writer = None
        try:
            out = Path(p["output_dir"])
            out.mkdir(parents=True, exist_ok=True)
            named = inside(out, path_component(p["name"] or time.strftime("capture-%Y%m%d-%H%M%S"), "recording name"))
            stem = unused_stem(named)
            if stem != named:
                self.ctx.log.warning("recorder.name_taken", f"{named.name}.mcap exists (an earlier recording, kept): "
                                     f"recording to {stem.name}.mcap", file=str(stem) + ".mcap")
            self.writer = RecordingWriter(
                stem, compression=p["compression"], chunk_size=int(p["chunk_mb"] * (1 << 20)),
                compress_large=p["compress_large"],
                split_bytes=int(p["split_mb"] * (1 << 20)), split_seconds=p["split_s"], fsync=p["fsync"],
                metadata={"lightstage": {"software": software(), "python": platform.python_version(),
                                         "host": platform.node(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                         "recorder": self.ctx.name}},
                attachments=self._attachments(), stats=self._stats_record, io=p["io"])
        except (OSError, UnsafeName) as exc:
            self.error = f"cannot record to {p['output_dir']}: {getattr(exc, 'strerror', None) or exc}"
            self.ctx.log.error("recorder.cannot_write", self.error, output_dir=p["output_dir"])
            self.ctx.stop("cannot write", code=1)
            return
        self.queue = ByteQueue(int(p["queue_mb"] * (1 << 20)))
        self.thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self.thread.start()
        io = "direct" if self.writer.direct else "buffered"
        if p["io"] == "direct" and not self.writer.direct:
            self.ctx.log.warning("recorder.no_direct_io", f"{out} does not allow O_DIRECT: writing through the page cache")
        self.ctx.log.info("recorder.start", f"recording to {self.writer.files[0]} ({io} I/O)",
                          topics=self.ctx.subscribed_topics("topics"), io=io)

    def _attachments(self) -> dict:
        attachments = {}
        run_dir = getattr(self.ctx, "wiring", None) and self.ctx.wiring.run_dir
        if run_dir and (Path(run_dir) / "launch.json").exists():
            desc = (Path(run_dir) / "launch.json").read_bytes()
            attachments["launch.json"] = ("application/json", desc)
            text = json.loads(desc).get("text")
            if text:
                attachments["launch.yaml"] = ("application/yaml", text.encode())
        return attachments

    def on_message(self, port, raw, meta):
        if self.writer is None:
            return
        if self.error:
            self.lost_write_failed += 1
            self._fail()
            return
        if not self.first_receive:
            self.first_receive = time.monotonic()
        if raw.session:
            self.sessions[raw.session] = self.sessions.get(raw.session, 0) + 1
            while len(self.sessions) > 64:
                self.sessions.pop(next(iter(self.sessions)))
        if meta.schema == "SessionStart" and self.sessions.get(raw.session) == 1:
            try:
                msg, _ = decode(raw.frames)
                item = ("meta", f"session:{msg.session}", {
                    "layout_hash": msg.layout_hash, "pattern_set": msg.pattern_set, "cameras": json.dumps(msg.cameras),
                    "calibration": json.dumps(msg.calibration), "bit_depth": str(msg.bit_depth)})
                self.queue.put(item, 0, lambda: self.ctx.stopping)
            except DecodeError:
                pass
        # A full queue blocks here, which stops this node reading its sockets, which makes the
        # publishers wait: back-pressure all the way, no message dropped.
        if not self.queue.put(("msg", meta.topic, raw.header, raw.payload()), meta.nbytes,
                              lambda: self.ctx.stopping or bool(self.error)):
            if self.error:
                self.lost_write_failed += 1
            else:
                self.lost_at_shutdown += 1

    def _write_loop(self):
        while True:
            item = self.queue.get(0.1)
            if item is None:
                if self.queue.closed:
                    return
                continue
            try:
                if item[0] == "msg":
                    _, topic, header, payload = item
                    self.writer.add(topic, header, payload)
                    self.written += 1
                    self.last_write = time.monotonic()
                elif item[0] == "split":
                    closed = self.writer.files[-1]
                    self.writer.split()
                    item[1]["file"] = str(closed)
                    item[1]["done"].set()
                else:
                    _, name, data = item
                    self.writer.add_metadata(name, data, every_file=True)
            except OSError as exc:  # disk full, folder gone: the node stops, saying so
                self.error = f"cannot write {self.writer.files[-1]}: {exc.strerror or exc}"
                self.lost_write_failed += 1 + self.queue.drain()
                self.ctx.log.error("recorder.write_failed", self.error, file=str(self.writer.files[-1]))
                return

    def _fail(self) -> None:
        """Stop (from the main thread) once the writer has failed: exit code 1, the reason in the log."""
        if not self.ctx.stopping:
            self.ctx.stop(f"recording failed: {self.error}", code=1)

    def on_command(self, name, args):
        if name == "status":
            return {"file": str(self.writer.files[-1]) if self.writer else "", "error": self.error or "",
                    "received": sum(self.sessions.values()), "written": self.written,
                    "in_file": self.writer.committed if self.writer else 0, "sessions": dict(self.sessions),
                    "lost": self.lost_write_failed + self.lost_at_shutdown}
        if name == "split":  # close the file (complete, readable) and go on in the next one
            if self.writer is None or self.error:
                raise CommandError(f"not recording: {self.error or 'no writer'}")
            item = {"done": threading.Event()}
            self.queue.put(("split", item), 0, lambda: self.ctx.stopping)
            if not item["done"].wait(30.0):
                raise CommandError("the writer did not reach the split within 30 s")
            return {"closed": item["file"], "file": str(self.writer.files[-1])}
        return super().on_command(name, args)

    def _counters(self) -> dict:
        counters = getattr(self.ctx, "counters", None)
        topics = counters.as_dict() if counters is not None else {}
        return {t: {k: c[k] for k in ("in_msgs", "in_bytes", "drops", "decode_errors", "publisher_restarts")}
                for t, c in topics.items() if c.get("in_msgs") or c.get("drops") or c.get("decode_errors")}

    def _stats_record(self) -> dict:
        return {"topics": self._counters(), "written": self.written, "lost_at_shutdown": self.lost_at_shutdown,
                "lost_write_failed": self.lost_write_failed, "error": self.error or "",
                "timing": {"first_receive_s": self.first_receive, "last_write_s": self.last_write}}

    def on_stop(self):
        if self.writer is None:
            return
        deadline = time.monotonic() + 1.2  # inside the node's 2 s shutdown budget
        while self.queue.items and time.monotonic() < deadline and self.thread.is_alive():
            time.sleep(0.01)
        left = self.queue.drain()
        self.queue.close()
        self.thread.join(0.5)
        if left:
            if self.error:
                self.lost_write_failed += left
            else:
                self.lost_at_shutdown += left
                self.ctx.log.error("recorder.lost_at_shutdown", f"{left} queued messages could not be written in time")
        try:
            self.writer.close()
        except OSError as exc:
            self.error = self.error or f"cannot finish {self.writer.files[-1]}: {exc.strerror or exc}"
            self.ctx.log.error("recorder.close_failed", str(exc))
        in_file = self.writer.committed
        text = f"{in_file} messages in {len(self.writer.files)} file(s)"
        if self.error:
            self.ctx.log.error("recorder.incomplete", f"{text}; {self.lost_write_failed + (self.written - in_file)} "
                               f"received messages are not in them: {self.error}",
                               files=[str(f) for f in self.writer.files])
            self.ctx.stop("recording failed", code=1)
        else:
            self.ctx.log.info("recorder.stop", text, files=[str(f) for f in self.writer.files])

    def stats_extra(self):
        if self.writer is None:
            return {"error": self.error or ""}
        return {"written": self.written, "in_file": self.writer.committed, "queued": len(self.queue.items),
                "queued_bytes": self.queue.bytes, "io": "direct" if self.writer.direct else "buffered",
                "first_receive_s": self.first_receive, "last_write_s": self.last_write,
                "file": str(self.writer.files[-1]), "file_bytes": self.writer.position, "error": self.error or "",
                "lost_at_shutdown": self.lost_at_shutdown, "lost_write_failed": self.lost_write_failed}


if __name__ == "__main__":
    main(SPEC, RecorderNode)
