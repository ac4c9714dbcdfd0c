"""Player node process (``python -m nodes.player``).

Republishes a recording verbatim. A damaged recording is played up to and
past its damage (the reader skips what fails its CRC or does not parse); a
message whose data is not a wire message is skipped; every one of these is
logged and counted, and the node then exits with code 1. Sessions the
recording never ended get a SessionEnd (``ledger.py``) so the replay ends.
"""

from __future__ import annotations

import time

from lightstage.messages.recording import RecordingError, open_recording
from lightstage.messages.wire import DecodeError, decode_header
from lightstage.nodes.runtime import NodeLogic, main
from .ledger import SessionLedger
from .spec import SPEC, end_topic


class PlayerNode(NodeLogic):
    def on_start(self):
        self.published = 0
        self.loops = 0
        self.skipped = 0  # messages that could not be republished
        self.iterator = None
        self.ledger = SessionLedger()
        try:
            self.recording = open_recording(self.params["file"])
        except RecordingError as exc:
            self.ctx.log.error("player.bad_recording", str(exc))
            self.ctx.stop("bad recording", code=2)
            return
        if not self.recording.complete:
            self.ctx.log.warning("player.incomplete", "recording has no index (recorder killed?): reading it in "
                                 "file order; `lightstage bag recover` makes it whole")
        for line in self.recording.damage:
            self.ctx.log.error("player.damaged", f"damaged recording: {line}")
        self.end_topic = end_topic(self.recording.channels, self.params)

    def on_graph_ready(self):
        if hasattr(self, "recording"):
            self.ctx.call_later(self.params["start_delay_s"], self._begin)

    def _begin(self):
        self.iterator = self.recording.messages(self.params["topics"], on_damage=lambda line: self.ctx.log.error(
            "player.damaged", f"damaged recording: {line}"))
        self.ledger = SessionLedger()
        self.pending = None
        self.t0_log = None
        self.t0_wall = self.ctx.monotonic()
        self._tick()

    def _next(self):
        try:
            return next(self.iterator, None)
        except RecordingError as exc:  # the reader could not go on: what was read is out
            self.ctx.log.error("player.read_failed", str(exc))
            self.skipped += 1
            return None

    def _tick(self):
        rate = self.params["rate"]
        burst_end = self.ctx.monotonic() + 0.05  # yield to the event loop now and then
        while not self.ctx.stopping:
            if self.pending is None:
                self.pending = self._next()
                if self.pending is None:
                    return self._done()
            msg = self.pending
            if rate > 0:
                if self.t0_log is None:
                    self.t0_log = msg.log_time
                due = self.t0_wall + (msg.log_time - self.t0_log) / 1e9 / rate
                wait = due - self.ctx.monotonic()
                if wait > 0:
                    self.ctx.call_later(wait, self._tick)
                    return
            self.pending = None
            try:
                payload = msg.payload()
                header = decode_header(payload[0])
            except (RecordingError, DecodeError, IndexError) as exc:
                self.skipped += 1
                self.ctx.log.error("player.bad_message", f"recorded message {msg.sequence} on {msg.topic} is not a "
                                   f"wire message ({exc}); skipped", topic=msg.topic, skipped=self.skipped)
                continue
            topic = self.params["remap"].get(msg.topic, msg.topic)
            self.ctx.publish_raw(topic, payload)
            self.ledger.observe(header)
            self.published += 1
            fixed = self.ledger.correction(header)
            if fixed is not None and self.end_topic is not None:
                self.ctx.log.warning("player.lost_frames", f"session {fixed.session}: {fixed.reason} "
                                     f"({fixed.steps_done} of {fixed.steps_total} steps)", session=fixed.session)
                fixed.capture_ns = time.time_ns()
                self.ctx.publish(self.end_topic, fixed)
            if self.ctx.monotonic() > burst_end:
                self.ctx.call_later(0.0, self._tick)
                return

    def _done(self):
        for end in self.ledger.owed():
            if self.end_topic is None:
                self.ctx.log.error("player.unended", f"session {end.session} never ended in the recording and "
                                   f"there is no SessionEnd topic to say so")
                continue
            self.ctx.log.warning("player.unended", f"session {end.session}: {end.reason} ({end.steps_done} of "
                                 f"{end.steps_total} steps)", session=end.session)
            end.capture_ns = time.time_ns()
            self.ctx.publish(self.end_topic, end)
        self.loops += 1
        self.ctx.log.info("player.done", f"replayed {self.published} messages", loops=self.loops,
                          skipped=self.skipped, damaged=len(self.recording.damage))
        failed = bool(self.skipped or self.recording.damage)
        if self.params["loop"]:
            self.ctx.call_later(0.0, self._begin)
        elif self.params["exit_when_done"]:
            self.ctx.call_later(self.params["linger_s"], lambda: self.ctx.stop(
                "recording done" + (" (damaged: see the log)" if failed else ""), code=1 if failed else 0))

    def stats_extra(self):
        return {"published": getattr(self, "published", 0), "loops": getattr(self, "loops", 0),
                "skipped": getattr(self, "skipped", 0),
                "damaged": len(self.recording.damage) if hasattr(self, "recording") else 0}


if __name__ == "__main__":
    main(SPEC, PlayerNode)
