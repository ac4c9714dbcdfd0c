"""Separator node process (``python -m nodes.separator``): the shell around :class:`~.pairing.Pairing`."""

from __future__ import annotations

import time

from lightstage.messages.types import Frame, SessionEnd, SessionStart
from lightstage.nodes.runtime import NodeLogic, main
from lightstage.nodes.runtime.machine import Driver
from . import fused
from .pairing import FrameArrived, Pairing, PairingConfig, PublishSeparated, SessionEnded, SessionStarted
from .spec import SPEC


class SeparatorNode(NodeLogic):
    def on_start(self):
        p = self.params
        self.pairing = Pairing(PairingConfig(p["exposure_rtol"], p["max_pending"], p["end_grace_s"], p["start_wait_s"],
                                             int(p["hold_max_mb"] * (1 << 20))))
        self.driver = Driver(self.ctx, self.pairing, self._execute)
        t0 = time.monotonic()

        def done(compiled, error) -> None:
            if error is not None:
                self.ctx.log.warning("separator.kernel", f"the compiled separation could not be loaded ({error}); "
                                     f"separating with numpy, ~2x the CPU time")
            elif compiled:
                self.ctx.log.info("separator.kernel", f"compiled the separation kernel in "
                                  f"{time.monotonic() - t0:.1f} s (once per installation: numba caches it)")

        # on the worker thread: pairs that come first are separated by numpy, to the same bits
        self.ctx.run_in_background(fused.load, done)

    def on_message(self, port, msg, meta):
        if isinstance(msg, SessionStart):
            self.driver.feed(SessionStarted(msg))
        elif isinstance(msg, SessionEnd):
            self.driver.feed(SessionEnded(msg))
        elif isinstance(msg, Frame):
            self.driver.feed(FrameArrived(msg))

    def _execute(self, action):
        if isinstance(action, PublishSeparated):
            self.ctx.publish("separated", action.message)
            return None
        raise TypeError(f"unknown action {action!r}")

    def stats_extra(self):
        if not hasattr(self, "pairing"):
            return {}
        return dict(self.pairing.counts, pending=len(self.pairing.pending), early=len(self.pairing.early))


if __name__ == "__main__":
    main(SPEC, SeparatorNode)
