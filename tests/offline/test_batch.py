"""`lightstage batch` on a real Dask local cluster: recorded sessions reprocessed to the live graph's maps bit
for bit, a re-run that skips what is done, and a broken input that is reported while the rest finish."""

import json
import subprocess
import sys

import numpy as np
import pytest

from lightstage.nodes.roughness.mapfiles import read_maps
from tests.conftest import ROOT
from tests.offline.test_offline import sim_folder
from tests.recorder.test_record_replay import record

pytestmark = pytest.mark.slow


def batch(*args):
    return subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "batch", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_batch_reprocesses_recordings_like_the_graph_skips_done_work_and_reports_failures(launch, tmp_path):
    results, _ = record(launch, tmp_path, sessions=2, res=64)
    rec = tmp_path / "rec" / "session.mcap"
    broken = tmp_path / "broken"
    sim_folder(broken, scene="sphere", size=32)
    next(broken.glob("*.png")).unlink()  # a photograph missing: this job fails, the others finish
    out = tmp_path / "batch"
    first = batch(rec, broken, "--out", out, "--workers", 2)
    assert first.returncode == 1, first.stderr[-3000:]
    summary = json.loads(first.stdout)
    assert summary["jobs"] == 3 and summary["done"] == 2 and summary["tables"] == 1
    assert len(summary["failed"]) == 1 and "broken" in summary["failed"][0]["job"]
    for res in results:  # the graph's own maps, bit for bit
        live, _ = read_maps(tmp_path / "live" / res["session"] / "cam0")
        again, side = read_maps(out / res["session"] / "cam0")
        assert set(live) == set(again)
        for name in live:
            assert np.array_equal(live[name], again[name]), name
    second = batch(rec, "--out", out, "--workers", 1)
    assert second.returncode == 0, second.stderr[-3000:]
    assert json.loads(second.stdout) | {"folders": None} == {"jobs": 2, "done": 0, "skipped": 2, "failed": [],
                                                              "tables": 1, "workers": 1, "folders": None}
