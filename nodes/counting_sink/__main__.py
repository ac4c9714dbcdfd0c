import json
import os
import time

import numpy as np

from lightstage.nodes.runtime import NodeLogic, main
from .spec import SPEC

# tests of a node that is slow to come up (before it binds or says hello: a driver's import, a device that does
# not answer) delay the process here
time.sleep(float(os.environ.get("COUNTING_SINK_IMPORT_DELAY_S", "0")))


class CountingSink(NodeLogic):
    def on_start(self):
        # tests of the wait for the publishers' confirmations start this node slowly on purpose (a camera opening)
        time.sleep(float(os.environ.get("COUNTING_SINK_ON_START_DELAY_S", "0")))
        self.count = 0
        self.bad = 0
        self.bytes = 0
        self.steps: list[int] = []
        self.first_t = self.last_t = None
        self.latency_ns: list[int] = []

    def on_message(self, port, msg, meta):
        self.count += 1
        self.bytes += meta.nbytes
        now = time.monotonic()
        self.first_t = self.first_t or now
        self.last_t = now
        self.steps.append(msg.step)
        self.latency_ns.append(time.time_ns() - meta.publish_ns)
        if self.params["verify"]:
            img = msg.image
            row = img[min(1, img.shape[0] - 1)]
            expected = (np.arange(row.shape[0]) + 7 * min(1, img.shape[0] - 1)) % 251
            got = row if row.ndim == 1 else row[:, 0]
            if not np.array_equal(got.astype(np.int64), expected):
                self.bad += 1
        if self.params["slow_s"]:
            time.sleep(self.params["slow_s"])
        if self.params["crash_after"] and self.count >= self.params["crash_after"]:
            self.ctx.log.error("sink.crash", "crashing on purpose", count=self.count)
            self._write_summary()
            os._exit(3)
        if self.params["exit_after"] and self.count >= self.params["exit_after"]:
            self.ctx.stop("received enough")

    def summary(self) -> dict:
        counters = getattr(self.ctx, "counters", {})
        topics = counters.as_dict() if hasattr(counters, "as_dict") else {}
        elapsed = (self.last_t - self.first_t) if self.count > 1 else 0.0
        return {"count": self.count, "bad": self.bad, "bytes": self.bytes, "elapsed_s": elapsed,
                "steps_in_order": self.steps == sorted(self.steps), "unique_steps": len(set(self.steps)),
                "first_step": self.steps[0] if self.steps else None,
                "median_latency_ms": float(np.median(self.latency_ns)) / 1e6 if self.latency_ns else None,
                "topics": topics}

    def _write_summary(self):
        path = self.params["summary_path"]
        if path:
            tmp = path + ".tmp"
            with open(tmp, "w") as fh:
                json.dump(self.summary(), fh)
            os.replace(tmp, path)

    def on_stop(self):
        self._write_summary()
        # tests of the launcher's shutdown stages stop this node slowly on purpose
        time.sleep(float(os.environ.get("COUNTING_SINK_STOP_DELAY_S", "0")))

    def stats_extra(self):
        return {"count": self.count, "bad": self.bad}


if __name__ == "__main__":
    # Tests of the slow-joiner handling start this node late on purpose.
    time.sleep(float(os.environ.get("COUNTING_SINK_STARTUP_DELAY_S", "0")))
    main(SPEC, CountingSink)
