"""HDR merge benchmark: merging an exposure set against a memory-bound floor, in the same run.

    python -m tools.bench.hdr [--megapixels 4] [--brackets 4] [--repeats 5]

A light state photographed at ``--brackets`` exposures (RGB uint16 frames of
``--megapixels``, a quarter of their pixels clipped in the longest) is merged
by :func:`nodes.separator.hdr.merge_brackets` (noise-optimal weights, the
clipping mask, the effective exposure map). Timed side by side, interleaved:

* ``merge``: the merge, all its outputs;
* ``floor``: one pass that reads every bracket once (converted to float32,
  as any merge must) and writes the merged image once.

Prints one JSON line with s/MP for both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from lightstage.messages.types import Frame
from lightstage.nodes.separator.hdr import merge_brackets


def frames(megapixels: float, brackets: int, rng) -> list[Frame]:
    side = int(round((megapixels * 1e6) ** 0.5))
    x = np.exp(rng.uniform(np.log(10.0), np.log(4e6), (side, side, 3)))  # DN/s over 5.6 decades
    out = []
    for i in range(brackets):
        t = 0.01 / 4 ** i
        img = np.clip(np.rint(x * t + 64), 0, 65535).astype(np.uint16)
        out.append(Frame(camera="c", pattern="full", polarization="cross", step=0, exposure_s=t, gain=1.0,
                         black_level=64.0, white_level=65535.0, bit_depth=16, intrinsics=[], pose=[],
                         noise={"e_per_dn": 2.0, "read_noise_dn": 2.0}, radiance_scale=0.0, backend="bench",
                         image=img, session="s", bracket=i, brackets=brackets))
    return out


def floor_pass(fs: list[Frame]) -> np.ndarray:
    out = np.zeros(fs[0].image.shape, np.float32)
    for f in fs:
        out += f.image.astype(np.float32)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--megapixels", type=float, default=4.0)
    ap.add_argument("--brackets", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    fs = frames(args.megapixels, args.brackets, np.random.default_rng(0))
    merge_brackets(fs)  # warm-up
    t_merge, t_floor = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        floor_pass(fs)
        t_floor.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        merge_brackets(fs)
        t_merge.append(time.perf_counter() - t0)
    mp = fs[0].image.shape[0] * fs[0].image.shape[1] / 1e6
    merge, floor = statistics.median(t_merge), statistics.median(t_floor)
    print(json.dumps({"benchmark": "hdr_merge", "megapixels": round(mp, 2), "brackets": args.brackets,
                      "channels": 3, "merge_s_per_MP": round(merge / mp, 4), "floor_s_per_MP": round(floor / mp, 4),
                      "ratio_to_floor": round(merge / floor, 2),
                      "ratios_per_repeat": [round(a / b, 2) for a, b in zip(t_merge, t_floor)]}))


if __name__ == "__main__":
    main()
