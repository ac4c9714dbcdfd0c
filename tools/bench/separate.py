"""Separation benchmark: one cross/parallel pair separated against a memory-bound floor, in the same run.

    python -m lightstage.tools.bench.separate [--megapixels 4] [--repeats 7]

A pair of RGB uint16 frames of ``--megapixels`` (1 % of the pixels clipped)
is separated by :func:`nodes.separator.separate.separate` (the separator
node's work for each pair: specular, diffuse, the saturation mask). Timed
side by side, interleaved:

* ``separate``: the separation, all its outputs, in fresh arrays as the node
  makes them, by the compiled pass (``nodes/separator/fused.py``, loaded
  beforehand as the node loads it at its start);
* ``numpy``: the same by the reference numpy passes (``kernel="numpy"``);
* ``floor``: one pass that reads both frames once and writes both float32
  outputs once (``np.subtract`` and ``np.multiply`` casting into fresh
  arrays), the least any separation must move.

Prints one JSON line with s/MP for each, the ratios to the floor, the per-repeat ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from lightstage.messages.types import Frame
from lightstage.nodes.separator import fused
from lightstage.nodes.separator.separate import separate


def pair(megapixels: float, rng) -> tuple[Frame, Frame]:
    side = int(round((megapixels * 1e6) ** 0.5))
    diffuse = rng.uniform(500, 30000, (side, side, 3))
    specular = rng.exponential(3000, (side, side, 3))
    out = []
    for pol, dn in (("cross", diffuse / 2), ("parallel", diffuse / 2 + specular)):
        img = np.clip(np.rint(dn + 64), 0, 65535).astype(np.uint16)
        img[rng.random((side, side)) < 0.01] = 65535
        out.append(Frame(camera="c", pattern="full", polarization=pol, step=0, exposure_s=0.05, gain=1.0,
                         black_level=64.0, white_level=65535.0, bit_depth=16, intrinsics=[], pose=[],
                         noise={"e_per_dn": 2.0, "read_noise_dn": 2.0}, radiance_scale=0.0, backend="bench",
                         image=img, session="s"))
    return out[0], out[1]


def floor_pass(cross: Frame, parallel: Frame) -> tuple[np.ndarray, np.ndarray]:
    return (np.subtract(parallel.image, cross.image, dtype=np.float32),
            np.multiply(cross.image, np.float32(2), dtype=np.float32))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--megapixels", type=float, default=4.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    cross, parallel = pair(args.megapixels, np.random.default_rng(0))
    fused.load()
    separate(cross, parallel)  # warm-up
    separate(cross, parallel, kernel="numpy")
    t_sep, t_numpy, t_floor = [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        floor_pass(cross, parallel)
        t_floor.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        separate(cross, parallel)
        t_sep.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        separate(cross, parallel, kernel="numpy")
        t_numpy.append(time.perf_counter() - t0)
    mp = cross.image.shape[0] * cross.image.shape[1] / 1e6
    sep, num, floor = statistics.median(t_sep), statistics.median(t_numpy), statistics.median(t_floor)
    print(json.dumps({"benchmark": "separate", "megapixels": round(mp, 2), "channels": 3,
                      "separate_s_per_MP": round(sep / mp, 4), "numpy_s_per_MP": round(num / mp, 4),
                      "floor_s_per_MP": round(floor / mp, 4), "ratio_to_floor": round(sep / floor, 2),
                      "numpy_ratio_to_floor": round(num / floor, 2), "numpy_over_fused": round(num / sep, 2),
                      "ratios_per_repeat": [round(a / b, 2) for a, b in zip(t_sep, t_floor)],
                      "numpy_ratios_per_repeat": [round(a / b, 2) for a, b in zip(t_numpy, t_floor)]}))


if __name__ == "__main__":
    main()
