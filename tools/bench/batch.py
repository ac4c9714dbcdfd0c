"""Batch reprocessing benchmark: sessions per minute on a Dask local cluster against the number of workers,
and the Dask path's overhead against running the same jobs directly in one process.

    python -m lightstage.tools.bench.batch [--sessions 8] [--size 256]

Makes ``--sessions`` simulated capture folders (each its own session id, so none is skipped), then, side by
side in one run: the jobs called one after another in this process (``tools.batch.run_job``), and
``lightstage batch``'s path on a local cluster of 1 and of 2 worker processes (each into a fresh output
folder). The cluster's start-up is timed apart and not counted in the rate. Prints a table, then one JSON
line. Target: overhead of the 1-worker cluster <= 10 % of the direct run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def make_folders(root: Path, n: int, size: int) -> list[Path]:
    from lightstage.messages.layouts import even_layout
    from lightstage.messages.patterns import pattern_set
    from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
    from lightstage.nodes.camera.sim.scenes import SimCamera
    from lightstage.tools.capture_folder import write_folder

    layout, patterns, sensor, cam = even_layout(), pattern_set("isotropic"), SensorParams(), SimCamera(size, size)
    folders = []
    for i in range(n):
        session = f"bench{i:03d}"
        rig = SimRig(session, "cam0", cam, layout, patterns, 16, {"name": "orange"}, sensor)
        shots = [(pat, pol, rig.photograph(step, 0, pat, pol),
                  {"exposure_s": sensor.exposure_s, "gain": sensor.gain, "black_level": sensor.black_level,
                   "white_level": sensor.white_level})
                 for step, (pol, pat) in enumerate((pol, pat) for pol in ("cross", "parallel") for pat in patterns)]
        folders.append(write_folder(root / session, shots, session=session, camera="cam0", layout="even",
                                    layout_hash=layout.hash, patterns=list(patterns), bit_depth=16,
                                    intrinsics=cam.K, pose=cam.pose, radiance_scale=sensor.radiance_scale,
                                    noise=sensor.noise_model(), scene={"name": "orange"}))
    return folders


def main(argv=None) -> None:
    from dask.distributed import Client, LocalCluster, wait

    from lightstage.tools.batch import Job, run_job
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="lsbatch-") as d:
        root = Path(d)
        jobs = [Job(str(f)) for f in make_folders(root / "in", args.sessions, args.size)]
        run_job(jobs[0], str(root / "warm"))  # the table and the imports, out of every measurement
        t0 = time.perf_counter()
        for job in jobs:
            run_job(job, str(root / "direct"))
        direct_s = time.perf_counter() - t0
        rows = {"direct": {"workers": 1, "seconds": round(direct_s, 2),
                           "sessions_per_min": round(60 * len(jobs) / direct_s, 1)}}
        for workers in (1, 2):
            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=40)
            client = Client(cluster)
            client.run(run_job, jobs[0], str(root / f"warm{workers}"))  # each worker's imports and table load
            startup_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            futures = [client.submit(run_job, job, str(root / f"dask{workers}"), pure=False) for job in jobs]
            wait(futures)
            assert all(f.result()["status"] == "done" for f in futures)
            seconds = time.perf_counter() - t0
            client.close()
            cluster.close()
            rows[f"dask_{workers}"] = {"workers": workers, "seconds": round(seconds, 2),
                                       "sessions_per_min": round(60 * len(jobs) / seconds, 1),
                                       "startup_s": round(startup_s, 2)}
    overhead = rows["dask_1"]["seconds"] / rows["direct"]["seconds"] - 1
    for name, r in rows.items():
        print(f"{name:8s} workers {r['workers']}  {r['seconds']:7.2f} s  {r['sessions_per_min']:6.1f} sessions/min"
              + (f"  (cluster start {r['startup_s']:.1f} s, not counted)" if "startup_s" in r else ""),
              file=sys.stderr)
    print(f"Dask overhead (1 worker vs direct): {100 * overhead:+.1f} %  (target <= 10 %)", file=sys.stderr)
    print(json.dumps({"benchmark": "batch", "sessions": len(jobs), "size": args.size, "rows": rows,
                      "overhead": round(overhead, 3), "meets_target": overhead <= 0.10}))


if __name__ == "__main__":
    main()
