"""The separation benchmark runs and reports what it names (a smoke test: its figures come from the command)."""

import json

from lightstage.tools.bench import separate


def test_separate_bench_reports_both_separations_against_their_floor(capsys):
    separate.main(["--megapixels", "0.05", "--repeats", "3"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["benchmark"] == "separate" and out["channels"] == 3 and len(out["ratios_per_repeat"]) == 3
    assert out["separate_s_per_MP"] > 0 and out["floor_s_per_MP"] > 0 and out["numpy_s_per_MP"] > 0
    assert len(out["numpy_ratios_per_repeat"]) == 3
    # the ratio of the medians (printed to 0.01) is the ratio of the s/MP (printed to 4 decimals: +-5e-5 each)
    sep, floor, half = out["separate_s_per_MP"], out["floor_s_per_MP"], 5e-5
    assert (sep - half) / (floor + half) - 0.005 <= out["ratio_to_floor"] <= (sep + half) / max(floor - half, 1e-9) + 0.005
