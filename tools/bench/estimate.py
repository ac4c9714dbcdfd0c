"""Map-estimation benchmark: the estimator against a memory-bound floor, in the same run.

    python -m tools.bench.estimate [--sizes 512,1024,2048,4096] [--repeats 3]

For each size, the simulator renders the ``orange`` scene under the
isotropic set (7 patterns; specular mono float32, diffuse RGB float32, the
separated inputs of the roughness node). Timed side by side:

* ``estimate``: :func:`nodes.roughness.estimate.estimate_maps`, every output
  including confidence, flags and validity (the table is built beforehand),
  with its default threads (one per core; also timed once with one thread);
* ``floor``: one tiled pass that reads every input once and writes every
  output once (the least any implementation must move through memory).

Peak memory is measured with tracemalloc (numpy reports its buffers there)
and given as a multiple of the input bytes. Prints a table, then one JSON
line. Targets at 2048 x 2048: time <= 6x the floor, peak <= 3x the inputs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tracemalloc

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut


def floor_pass(capture: Capture, out_shapes: dict, tile_px: int = 65536) -> dict:
    """Read every input once and write every output once, in the estimator's tiles."""
    h, w = capture.shape
    tile_rows = max(1, tile_px // w)
    outs = {k: np.empty(s, np.float32) for k, s in out_shapes.items()}
    for r0 in range(0, h, tile_rows):
        rows = slice(r0, min(h, r0 + tile_rows))
        acc = np.zeros((rows.stop - rows.start, w), np.float32)
        for img in capture.specular.values():
            acc += img[rows]
        for img in capture.diffuse.values():
            for c in range(img.shape[2]):
                acc += img[rows, :, c]
        for k, o in outs.items():
            o[rows] = acc[..., None] if o.ndim == 3 else acc
    return outs


def measure(size: int, repeats: int, program, lut) -> dict:
    cam = SimCamera(size, size)
    scene = make_scene("orange", cam)
    D, S = render_patterns(scene, LAYOUT, program)
    cap = Capture({p: S[i] for i, p in enumerate(program.patterns)},
                  {p: D[i] for i, p in enumerate(program.patterns)}, cam.K, cam.pose)
    del D, S
    input_bytes = sum(a.nbytes for a in cap.specular.values()) + sum(a.nbytes for a in cap.diffuse.values())
    res = estimate_maps(cap, program, lut)  # warm-up, and the output shapes for the floor
    shapes = {k: v.shape for k, v in res.maps.items()}
    output_bytes = sum(v.nbytes for v in res.maps.values())
    del res
    t_est, t_floor = [], []
    for _ in range(repeats):  # interleaved, so machine noise hits both alike
        t0 = time.perf_counter()
        floor_pass(cap, shapes)
        t_floor.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        estimate_maps(cap, program, lut)
        t_est.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    estimate_maps(cap, program, lut, workers=1)
    one_worker = time.perf_counter() - t0
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    estimate_maps(cap, program, lut)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    est, flo = statistics.median(t_est), statistics.median(t_floor)
    best_ratio = min(t_est) / min(t_floor)
    return {"size": size, "megapixels": size * size / 1e6, "input_MB": round(input_bytes / 1e6, 1),
            "output_MB": round(output_bytes / 1e6, 1), "estimate_s": round(est, 4), "floor_s": round(flo, 4),
            "ratio_to_floor": round(est / flo, 2), "workers": min(4, os.cpu_count() or 1),
            "estimate_1_worker_s": round(one_worker, 4), "ratio_of_best_times": round(best_ratio, 2),
            "estimate_s_per_MP": round(est / (size * size / 1e6), 4),
            # inputs live before and after; the peak counts them plus outputs and temporaries
            "peak_over_inputs": round((peak - base + input_bytes) / input_bytes, 2)}


LAYOUT = even_layout()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="512,1024,2048,4096")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    program = compile_program(LAYOUT, SETS["isotropic"], 16)
    lut = get_lut(program, LAYOUT)
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        r = measure(size, args.repeats, program, lut)
        rows.append(r)
        print(f"{size:5d}^2  estimate {r['estimate_s']:7.3f} s  floor {r['floor_s']:6.3f} s  ratio "
              f"{r['ratio_to_floor']:5.2f}  {r['estimate_s_per_MP']:.3f} s/MP  peak {r['peak_over_inputs']:.2f}x inputs",
              file=sys.stderr)
    main_row = next((r for r in rows if r["size"] == 2048), rows[-1])
    per_mp = [r["estimate_s_per_MP"] for r in rows]
    out = {"benchmark": "estimate", "pattern_set": "isotropic", "rows": rows,
           "at_2048": main_row, "target_ratio": 6.0, "target_peak": 3.0,
           "meets_target": main_row["ratio_to_floor"] <= 6.0 and main_row["peak_over_inputs"] <= 3.0,
           "time_growth": "linear in pixels" if max(per_mp) <= 1.5 * min(per_mp) else
           f"per-MP time varies {min(per_mp):.3f}..{max(per_mp):.3f} s"}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
