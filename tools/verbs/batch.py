"""`lightstage batch INPUTS... --out DIR`: reprocess many sessions on a Dask cluster (``tools/batch.py``)."""

from __future__ import annotations

import json
import os
import sys

from .common import fail


def register(sub) -> None:
    p = sub.add_parser("batch", help="reprocess every camera of every session of recordings / capture folders "
                                     "on a Dask cluster",
                       description="One task per (session, camera), through the graph's own separation and "
                                   "estimation code; tables built once, before the tasks; what is already "
                                   "done (same inputs, same software) is skipped; a failed task is reported "
                                   "and the rest finish (exit code 1). Prints one JSON line.")
    p.add_argument("inputs", nargs="+", help="recordings (.mcap), capture folders, or folders holding them")
    p.add_argument("--out", required=True, help="maps go to OUT/<session>/<camera>/")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=int, default=0, help="local cluster: worker processes (default: cores)")
    p.set_defaults(func=run)


def run(args) -> int:
    from lightstage.tools.batch import discover, prepare_tables, run_job
    from lightstage.tools.progress import StageBars
    try:
        jobs, starts = discover(args.inputs)
    except (OSError, ValueError) as exc:
        return fail(str(exc), 2)
    if not jobs:
        return fail(f"no session found in {', '.join(args.inputs)}", 2)
    tables = prepare_tables(starts)
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if args.scheduler:
        client = Client(args.scheduler)
    else:
        cluster = LocalCluster(n_workers=args.workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    out_root = os.path.abspath(args.out)
    results, failed = [], []
    try:
        futures = {client.submit(run_job, job, out_root, pure=False, key=f"lightstage-{i}-{job.session}-"
                                 f"{job.camera}"): job for i, job in enumerate(jobs)}
        with StageBars("batch", unit="job") as bars:
            for n, fut in enumerate(as_completed(futures), 1):
                job = futures[fut]
                try:
                    results.append(fut.result())
                except Exception as exc:  # noqa: BLE001 - one failed session must not stop the batch
                    failed.append({"job": job.label, "error": f"{type(exc).__name__}: {exc}"})
                    print(f"lightstage: {job.label}: {type(exc).__name__}: {exc}", file=sys.stderr)
                bars("jobs", n, len(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary = {"jobs": len(jobs), "done": sum(r["status"] == "done" for r in results),
               "skipped": sum(r["status"] == "skipped" for r in results), "failed": failed, "tables": tables,
               "workers": args.scheduler or (args.workers or os.cpu_count()), "folders": sorted(r["folder"] for r in results)}
    print(json.dumps(summary))
    return 1 if failed else 0
