"""Map-estimation benchmark: the estimator against a memory-bound floor, in the same run.

    python -m lightstage.tools.bench.estimate [--sizes 512,1024,2048,4096] [--repeats 3] [--scene orange]

For each size, the simulator renders the ``orange`` scene under the
isotropic set (7 patterns; specular mono float32, diffuse RGB float32, the
separated inputs of the roughness node; the orange covers 64 % of the
image, the rest has no specular signal; ``--scene`` picks another, each row
says its ``specular_fraction``). Timed side by side, interleaved:

* ``estimate``: :func:`nodes.roughness.estimate.estimate_maps`, every output
  including confidence, flags and validity (the table is built and the kernel
  compiled beforehand), the fused kernel with its default threads (one per
  core) and with one thread;
* ``numpy``: the reference numpy path (``kernel="numpy"``), default threads;
* ``without specular signal``: the estimate on one thread of the same
  photographs with the specular ones zero, so that it runs only what every
  pixel gets (the moments, the diffuse normal and albedo, writing every map):
  the row says what that part costs against the floor, and the rest, the
  specular stages, per pixel with specular signal;
* ``floor``: one tiled pass that reads every input the estimate reads once
  (not the second-order diffuse photographs: no map uses their moments,
  ``fused.diffuse_read``) and writes every output once at its dtype (the
  least any implementation must move through memory), on
  one thread and on as many as the estimate's default; each estimate is
  judged against the floor on as many threads;
* ``in_cache``: the estimate with its photographs and maps in cache (every
  k-th row of the photographs, ~65 000 pixels, 12.5 MB with its maps,
  inside the last-level cache; one thread, :func:`in_cache`), against the
  floor: what is left when memory is out of the picture, which no
  rearrangement of how it moves its bytes between memory and cache can
  remove.

Peak memory is measured with tracemalloc (numpy reports its buffers there;
the compiled kernel's own scratch, under 1 MB per thread at 4096 pixels a
row, comes from numba's allocator and is not counted) and given as a
multiple of the input bytes. Prints a table,
then one JSON line. Targets (issue 18) at 2048^2 and 4096^2: <= 2x the floor
with all cores and with one, peak <= 1.5x the inputs.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import statistics
import sys
import time
import tracemalloc
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness import fused
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut


def floor_pass(capture: Capture, out_layout: dict, tile_px: int = 65536, workers: int = 1) -> dict:
    """Read every input once and write every output once, in the estimator's tiles, on ``workers`` threads (numpy
    releases the GIL in its loops, as the kernel does), started as the estimator starts its own.

    ``out_layout``: each map's (shape, dtype), as the estimator returns it (the flags and validity are one byte
    a pixel: the floor writes what the estimator writes, no more)."""
    h, w = capture.shape
    tile_rows = max(1, tile_px // w)
    outs = {k: np.empty(s, dt) for k, (s, dt) in out_layout.items()}

    def tile(r0: int) -> None:
        rows = slice(r0, min(h, r0 + tile_rows))
        acc = np.zeros((rows.stop - rows.start, w), np.float32)
        for img in capture.specular.values():
            acc += img[rows]
        for img in capture.diffuse.values():
            for c in range(img.shape[2]):
                acc += img[rows, :, c]
        for k, o in outs.items():
            o[rows] = acc[..., None] if o.ndim == 3 else acc

    starts = range(0, h, tile_rows)
    if workers <= 1 or len(starts) == 1:  # as ``estimate_maps``: one tile runs on the calling thread, no pool
        for r0 in starts:
            tile(r0)
    else:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(tile, starts))
    return outs


def last_level_cache_bytes(default: int = 32 << 20) -> int:
    """The largest CPU cache's size (Linux sysfs), or ``default`` where it is not said."""
    sizes = []
    for f in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*/size"):
        with open(f) as fh:
            text = fh.read().strip().upper()
        unit = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
        sizes.append(int(text.rstrip("KMG")) * unit)
    return max(sizes, default=default)


def row_sample(cap: Capture, rows: int) -> Capture:
    """Every k-th row of the capture (k = height // rows, ``rows`` of them: its photographs and per-pixel maps,
    the rest as it is), as a capture of its own whose camera sees the same rays: the same mix of pixels as the
    whole image in a fraction of its bytes. A row v' of the sample is row r0 + k v' of the image, so the
    sample's camera has fy / k and cy' = (cy - r0 - 1/2) / k + 1/2 (pixel centres at v + 1/2); the
    normalised image coordinates are unchanged, and so is what a lens distortion does to them."""
    h, _ = cap.shape
    rows = min(rows, h)
    k = max(1, h // rows)
    r0 = (h - k * (rows - 1) - 1) // 2
    K = np.array(cap.K, float).copy()
    K[1, 1] /= k
    K[1, 2] = (K[1, 2] - r0 - 0.5) / k + 0.5

    def take(a):
        return np.ascontiguousarray(a[r0:r0 + k * (rows - 1) + 1:k])

    return dataclasses.replace(cap, specular={p: take(a) for p, a in cap.specular.items()},
                               diffuse={p: take(a) for p, a in cap.diffuse.items()}, K=K,
                               saturated=None if cap.saturated is None else take(cap.saturated),
                               scale_map=None if cap.scale_map is None else take(cap.scale_map))


def in_cache(cap: Capture, program, lut, repeats: int = 15, sample_px: int = 65536) -> dict:
    """The estimate with its photographs and maps in cache: a sample of the photographs' rows (:func:`row_sample`,
    ~``sample_px`` pixels, the image's mix of pixels; 12.5 MB with its maps for the isotropic set, inside the
    last-level cache) estimated on one thread right after estimating it, the fastest of ``repeats`` (the call's
    fixed costs, a few per cent at this size, included).

    Its time per pixel is what the estimate costs with its bytes already in cache rather than in memory
    (``measure`` sets it against the whole image's floor): if that is far above the floor, rearranging how the
    estimate moves its bytes between memory and cache cannot close the gap; only fewer operations can."""
    _, w = cap.shape
    sample = row_sample(cap, max(1, sample_px // w))
    res = estimate_maps(sample, program, lut, workers=1)
    sample_bytes = (sum(a.nbytes for a in sample.specular.values()) + sum(a.nbytes for a in sample.diffuse.values())
                    + sum(v.nbytes for v in res.maps.values()))
    del res
    times = []
    for _ in range(repeats):
        estimate_maps(sample, program, lut, workers=1)  # the sample's photographs and maps now in cache
        t0 = time.perf_counter()
        estimate_maps(sample, program, lut, workers=1)
        times.append(time.perf_counter() - t0)
    h_s, w_s = sample.shape
    return {"sample_rows": h_s, "sample_px": h_s * w_s, "sample_bytes_MB": round(sample_bytes / 1e6, 1),
            "last_level_cache_MB": round(last_level_cache_bytes() / 1e6, 1),
            "sample_specular_fraction": round(float(np.mean(sample.specular["full"] > 0)), 3),
            "estimate_s_per_MP": round(min(times) / (h_s * w_s / 1e6), 4)}


def _seconds(t: float) -> float:
    """A time to 4 significant figures: fixed decimals would leave a 64^2 floor one or two digits."""
    return float(f"{t:.4g}")


def measure(size: int, repeats: int, program, lut, numpy_repeats: int = 1, scene_name: str = "orange") -> dict:
    cam = SimCamera(size, size)
    scene = make_scene(scene_name, cam)
    D, S = render_patterns(scene, LAYOUT, program)
    cap = Capture({p: S[i] for i, p in enumerate(program.patterns)},
                  {p: D[i] for i, p in enumerate(program.patterns)}, cam.K, cam.pose)
    del D, S
    # the same photographs with no specular signal (written zeros: untouched zero pages would read faster)
    cap_dark = Capture({p: np.full_like(a, 0.0) for p, a in cap.specular.items()}, cap.diffuse, cam.K, cam.pose)
    # what the estimate reads of the photographs, and so the floor (see fused.diffuse_read)
    names, decode = program.decoder(list(program.patterns))
    read = fused.diffuse_read(decode, names)
    cap_read = Capture(cap.specular, {p: cap.diffuse[p] for p, r in zip(program.patterns, read) if r}, cam.K, cam.pose)
    input_bytes = sum(a.nbytes for a in cap.specular.values()) + sum(a.nbytes for a in cap.diffuse.values())
    specular_fraction = float(np.mean(cap.specular["full"] > 0))  # the pixels the specular stages run on
    res = estimate_maps(cap, program, lut)  # warm-up, and the outputs' layout for the floor
    layout = {k: (v.shape, v.dtype) for k, v in res.maps.items()}
    output_bytes = sum(v.nbytes for v in res.maps.values())
    del res
    workers = min(4, os.cpu_count() or 1)  # estimate_maps's default
    t_est, t_one, t_floor, t_floor_all, t_numpy, t_dark = [], [], [], [], [], []
    for i in range(repeats):  # interleaved, so machine noise hits all alike
        t0 = time.perf_counter()
        floor_pass(cap_read, layout)
        t_floor.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        floor_pass(cap_read, layout, workers=workers)
        t_floor_all.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        estimate_maps(cap, program, lut)
        t_est.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        estimate_maps(cap, program, lut, workers=1)
        t_one.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        estimate_maps(cap_dark, program, lut, workers=1)
        t_dark.append(time.perf_counter() - t0)
        if i < numpy_repeats:
            t0 = time.perf_counter()
            estimate_maps(cap, program, lut, kernel="numpy")
            t_numpy.append(time.perf_counter() - t0)
    cached = in_cache(cap, program, lut)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    estimate_maps(cap, program, lut)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    est, one = statistics.median(t_est), statistics.median(t_one)
    flo, flo_all = statistics.median(t_floor), statistics.median(t_floor_all)
    dark = statistics.median(t_dark)
    n_specular = int(np.count_nonzero(cap.specular["full"] > 0))
    return {"size": size, "scene": scene_name, "specular_fraction": round(specular_fraction, 3),
            "megapixels": size * size / 1e6, "input_MB": round(input_bytes / 1e6, 1),
            "input_read_MB": round((sum(a.nbytes for a in cap_read.specular.values())
                                    + sum(a.nbytes for a in cap_read.diffuse.values())) / 1e6, 1),
            "output_MB": round(output_bytes / 1e6, 1), "workers": workers,
            # each side on as many threads as the other: all cores against the floor on all cores, one against one
            "estimate_s": _seconds(est), "floor_s": _seconds(flo_all), "ratio_to_floor": round(est / flo_all, 2),
            "estimate_1_worker_s": _seconds(one), "floor_1_worker_s": _seconds(flo),
            "ratio_1_worker": round(one / flo, 2),
            "per_repeat_ratios": [round(e / f, 2) for e, f in zip(t_est, t_floor_all)],
            "per_repeat_ratios_1_worker": [round(e / f, 2) for e, f in zip(t_one, t_floor)],
            # one thread: the part every pixel gets against the floor, the rest per pixel with specular signal
            "without_specular_1_worker_s": _seconds(dark), "without_specular_ratio_1_worker": round(dark / flo, 2),
            "specular_stages_ns_per_specular_pixel": round((one - dark) / max(n_specular, 1) * 1e9, 1),
            "numpy_s": _seconds(statistics.median(t_numpy)) if t_numpy else None,
            "numpy_over_fused": round(statistics.median(t_numpy) / est, 2) if t_numpy else None,
            "estimate_s_per_MP": round(est / (size * size / 1e6), 4),
            # inputs live before and after; the peak counts them plus outputs and temporaries
            "peak_over_inputs": round((peak - base + input_bytes) / input_bytes, 2),
            # the estimate with its photographs and maps in cache (a sample of the same rows) against the floor
            "in_cache": {**cached, "ratio_1_worker": round(cached["estimate_s_per_MP"] / (flo / (size * size / 1e6)),
                                                          2)}}


LAYOUT = even_layout()
TARGET_RATIO, TARGET_PEAK = 2.0, 1.5  # issue 18, at 2048^2 and 4096^2


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="512,1024,2048,4096")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--numpy-repeats", type=int, default=1, help="runs of the reference numpy path (slow)")
    ap.add_argument("--scene", default="orange", help="simulator scene (orange: 64 %% of the image has specular "
                    "signal, plane 68 %%; the rows say which fraction)")
    args = ap.parse_args(argv)
    program = compile_program(LAYOUT, SETS["isotropic"], 16)
    lut = get_lut(program, LAYOUT)
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        r = measure(size, args.repeats, program, lut, args.numpy_repeats, args.scene)
        rows.append(r)
        print(f"{size:5d}^2  estimate {r['estimate_s']:7.3f} s vs floor {r['floor_s']:6.3f} s, ratio "
              f"{r['ratio_to_floor']:5.2f}  (1 thread {r['estimate_1_worker_s']:.3f} s vs {r['floor_1_worker_s']:.3f} s, "
              f"{r['ratio_1_worker']:.2f}; without specular signal {r['without_specular_ratio_1_worker']:.2f}, "
              f"specular stages {r['specular_stages_ns_per_specular_pixel']:.0f} ns a specular pixel)  "
              f"numpy path {r['numpy_s'] or float('nan'):.3f} s  peak {r['peak_over_inputs']:.2f}x inputs",
              file=sys.stderr)
        c = r["in_cache"]
        print(f"        with its photographs and maps in cache (1 row in {size // c['sample_rows']}, "
              f"{c['sample_bytes_MB']} MB with its maps), one thread: {c['estimate_s_per_MP']:.3f} s/MP, "
              f"{c['ratio_1_worker']:.2f}x the floor", file=sys.stderr)
    main_row = next((r for r in rows if r["size"] == 2048), rows[-1])
    judged = [r for r in rows if r["size"] >= 2048] or rows[-1:]
    per_mp = [r["estimate_s_per_MP"] for r in rows]
    out = {"benchmark": "estimate", "pattern_set": "isotropic", "scene": args.scene, "rows": rows,
           "at_2048": main_row, "target_ratio": TARGET_RATIO, "target_peak": TARGET_PEAK,
           "meets_target": all(max(r["ratio_to_floor"], r["ratio_1_worker"]) <= TARGET_RATIO
                               and r["peak_over_inputs"] <= TARGET_PEAK for r in judged),
           "time_growth": "linear in pixels" if max(per_mp) <= 1.5 * min(per_mp) else
           f"per-MP time varies {min(per_mp):.3f}..{max(per_mp):.3f} s"}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
