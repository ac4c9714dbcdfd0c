import time

import numpy as np

from lightstage.messages.types import Frame
from lightstage.nodes.runtime import NodeLogic, main
from .spec import SPEC


def synthetic_image(width: int, height: int, channels: int, dtype: str, content: str = "pattern") -> np.ndarray:
    """A deterministic test image.

    ``pattern``: value = (row * 7 + col) mod 251 (251 is prime, so rows differ), checkable by the sink.
    ``noise``: a shaded disc with Gaussian noise of a few DN, which compresses like a real photograph.
    """
    if content == "noise":
        v, u = np.mgrid[0:height, 0:width]
        r2 = ((u - width / 2) ** 2 + (v - height / 2) ** 2) / (0.4 * min(width, height)) ** 2
        top = 255 if dtype == "u1" else 40000
        base = np.where(r2 < 1, top * (0.3 + 0.6 * np.sqrt(np.clip(1 - r2, 0, 1))), top * 0.01)
        noisy = base + np.random.default_rng(0).normal(0, 0.01 * top ** 0.5 * 10, base.shape)
        img = np.clip(noisy, 0, top).astype(np.dtype(dtype))
    else:
        rows = np.arange(height, dtype=np.uint32)[:, None]
        cols = np.arange(width, dtype=np.uint32)[None, :]
        img = ((rows * 7 + cols) % 251).astype(np.dtype(dtype))
    return np.repeat(img[:, :, None], 3, axis=2) if channels == 3 else img


class SyntheticSource(NodeLogic):
    def on_start(self):
        p = self.params
        self.image = synthetic_image(p["width"], p["height"], p["channels"], p["dtype"], p["content"])
        self.image.flags.writeable = False
        self.sent = 0

    def on_graph_ready(self):
        self.ctx.call_later(self.params["start_delay_s"], self._tick)

    def _tick(self):
        p = self.params
        period = 1.0 / p["rate_hz"] if p["rate_hz"] > 0 else 0.0
        burst_end = time.monotonic() + 0.05  # yield to the loop now and then
        while p["count"] == 0 or self.sent < p["count"]:
            self.ctx.publish("frames", Frame(
                camera=self.ctx.name, pattern="full", polarization="cross", step=self.sent,
                exposure_s=0.01, gain=1.0, black_level=0.0, white_level=float(np.iinfo(np.uint16).max),
                bit_depth=16, intrinsics=[1, 0, 0, 0, 1, 0, 0, 0, 1], pose=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
                noise={}, radiance_scale=0.0, backend="synthetic", image=self.image, capture_ns=time.time_ns()))
            self.sent += 1
            if period or time.monotonic() > burst_end or self.ctx.stopping:
                break
        if p["count"] and self.sent >= p["count"]:
            self.ctx.log.info("source.done", f"published {self.sent} frames", count=self.sent)
            if p["exit_when_done"]:
                self.ctx.call_later(0.3, lambda: self.ctx.stop("done"))
            return
        self.ctx.call_later(period, self._tick)

    def stats_extra(self):
        return {"sent": self.sent}


if __name__ == "__main__":
    main(SPEC, SyntheticSource)
