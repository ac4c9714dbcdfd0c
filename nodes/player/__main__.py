"""Player node process (``python -m nodes.player``)."""

from __future__ import annotations

from messages.recording import RecordingError, open_recording
from nodes.runtime import NodeLogic, main
from .spec import SPEC


class PlayerNode(NodeLogic):
    def on_start(self):
        try:
            self.recording = open_recording(self.params["file"])
        except RecordingError as exc:
            self.ctx.log.error("player.bad_recording", str(exc))
            self.ctx.stop("bad recording")
            return
        if not self.recording.complete:
            self.ctx.log.warning("player.incomplete", "recording has no index (recorder killed?): reading it in "
                                 "file order; `lightstage bag recover` makes it whole")
        self.published = 0
        self.loops = 0
        self.iterator = None

    def on_graph_ready(self):
        if hasattr(self, "recording"):
            self.ctx.call_later(self.params["start_delay_s"], self._begin)

    def _begin(self):
        self.iterator = self.recording.messages(self.params["topics"])
        self.pending = None
        self.t0_log = None
        self.t0_wall = self.ctx.monotonic()
        self._tick()

    def _tick(self):
        rate = self.params["rate"]
        burst_end = self.ctx.monotonic() + 0.05  # yield to the event loop now and then
        while not self.ctx.stopping:
            if self.pending is None:
                self.pending = next(self.iterator, None)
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
            topic = self.params["remap"].get(msg.topic, msg.topic)
            self.ctx.publish_raw(topic, msg.payload())
            self.published += 1
            self.pending = None
            if self.ctx.monotonic() > burst_end:
                self.ctx.call_later(0.0, self._tick)
                return

    def _done(self):
        self.loops += 1
        self.ctx.log.info("player.done", f"replayed {self.published} messages", loops=self.loops)
        if self.params["loop"]:
            self.ctx.call_later(0.0, self._begin)
        elif self.params["exit_when_done"]:
            self.ctx.call_later(self.params["linger_s"], lambda: self.ctx.stop("recording done"))

    def stats_extra(self):
        return {"published": getattr(self, "published", 0), "loops": getattr(self, "loops", 0)}


if __name__ == "__main__":
    main(SPEC, PlayerNode)
