"""The map-writing benchmark runs and reports what it names (a smoke test: its figures come from the command)."""

import json

from lightstage.tools.bench import maps


def test_maps_bench_writes_every_compression_losslessly_against_zip(capsys):
    maps.main(["--size", "96", "--repeats", "2"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {r["compression"]: r for r in out["rows"]}
    assert out["benchmark"] == "maps" and {"zip", "rle", "none"} <= set(rows) and out["exr_maps"] >= 10
    assert rows["zip"]["time_over_zip"] == rows["zip"]["size_over_zip"] == 1.0
    for r in rows.values():
        assert r["lossless"] and r["exr_MB"] > 0 and len(r["per_repeat_s"]) == 2
    assert rows["none"]["size_over_zip"] > 1.0  # uncompressed is larger: the compressions were applied
