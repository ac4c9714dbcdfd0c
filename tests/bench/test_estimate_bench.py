"""The estimation benchmark runs and reports what it names (a smoke test: its figures come from the command)."""

import json

from lightstage.tools.bench import estimate


def test_estimate_bench_reports_both_kernels_both_thread_counts_and_the_floor(capsys):
    estimate.main(["--sizes", "64", "--repeats", "2"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    row = out["rows"][0]
    assert row["size"] == 64 and row["floor_s"] > 0 and row["estimate_s"] > 0 and row["numpy_s"] > 0
    assert len(row["per_repeat_ratios"]) == 2 and len(row["per_repeat_ratios_1_worker"]) == 2
    # each ratio is against the floor on as many threads; the seconds are printed to 4 significant figures
    # (0.05 % each), the ratios to 0.01 (at most 0.5 % of a ratio >= 1): 2 % is rounding with room, not noise
    assert row["floor_1_worker_s"] < row["estimate_1_worker_s"] and row["floor_s"] < row["estimate_s"]
    assert abs(row["ratio_1_worker"] / (row["estimate_1_worker_s"] / row["floor_1_worker_s"]) - 1) < 0.02
    assert abs(row["ratio_to_floor"] / (row["estimate_s"] / row["floor_s"]) - 1) < 0.02
    assert out["target_ratio"] == 2.0 and out["target_peak"] == 1.5 and isinstance(out["meets_target"], bool)
