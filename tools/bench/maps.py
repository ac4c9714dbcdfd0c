"""Map-writing benchmark: a session's map files with each EXR compression, side by side in one run.

    python -m lightstage.tools.bench.maps [--size 2048] [--repeats 3] [--workers 1]

The simulator renders the ``orange`` scene under the isotropic set and the
estimator makes its maps (as the roughness node does); then
:func:`nodes.roughness.mapfiles.write_maps` writes them, every file a
session gets (EXR, PNG previews, sidecar), once with each compression of
``EXR_COMPRESSIONS``, interleaved over ``--repeats`` rounds, on
``--workers`` threads (1: the CPU time it costs; the node's default is one
per core, at most 4). Each row: the median time, the EXR files' bytes, both
against ZIP's (the default) in the same run, and whether every EXR reads
back equal to the map written (NaN where NaN: all are lossless). Prints a
line per compression, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut
from lightstage.nodes.roughness.mapfiles import (EXR_COMPRESSIONS, compression_constant, fill_unmeasured, read_exr,
                                                 write_maps)


def orange_maps(size: int) -> dict:
    layout = even_layout()
    program = compile_program(layout, SETS["isotropic"], 16)
    cam = SimCamera(size, size)
    D, S = render_patterns(make_scene("orange", cam), layout, program)
    cap = Capture({p: S[i] for i, p in enumerate(program.patterns)}, {p: D[i] for i, p in enumerate(program.patterns)},
                  cam.K, cam.pose)
    return estimate_maps(cap, program, get_lut(program, layout)).maps


def available() -> list[str]:
    """The compressions this OpenEXR can write (zstd needs 3.5, htj2k 3.4)."""
    out = []
    for name in EXR_COMPRESSIONS:
        try:
            compression_constant(name)
        except ValueError:
            continue
        out.append(name)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    maps = orange_maps(args.size)
    names = available()
    times: dict[str, list[float]] = {n: [] for n in names}
    sizes, lossless = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for name in names:
                folder = Path(tmp) / f"{name}-{r}"
                t0 = time.perf_counter()
                doc = write_maps(folder, maps, {"session": "bench", "camera": "cam0"}, workers=args.workers,
                                 exr_compression=name)
                times[name].append(time.perf_counter() - t0)
                if r == 0:
                    exrs = {k: e["exr"] for k, e in doc["files"].items() if "exr" in e}
                    sizes[name] = sum((folder / f).stat().st_size for f in exrs.values())
                    lossless[name] = all(np.array_equal(read_exr(folder / f), fill_unmeasured(k, maps[k]),
                                                        equal_nan=True) for k, f in exrs.items())
    zip_s = statistics.median(times["zip"])
    rows = []
    for name in names:
        t = statistics.median(times[name])
        rows.append({"compression": name, "write_s": round(t, 3), "per_repeat_s": [round(x, 3) for x in times[name]],
                     "exr_MB": round(sizes[name] / 1e6, 1), "time_over_zip": round(t / zip_s, 2),
                     "size_over_zip": round(sizes[name] / sizes["zip"], 2), "lossless": lossless[name]})
        print(f"{name:6s} {t:6.2f} s ({rows[-1]['time_over_zip']:.2f}x zip)  EXR {sizes[name] / 1e6:6.1f} MB "
              f"({rows[-1]['size_over_zip']:.2f}x)  lossless {lossless[name]}", file=sys.stderr)
    print(json.dumps({"benchmark": "maps", "size": args.size, "workers": args.workers,
                      "maps": len(maps), "exr_maps": sum(1 for v in maps.values() if v.dtype != np.uint8),
                      "rows": rows}))


if __name__ == "__main__":
    main()
