"""The capture-throughput benchmark on a small real graph: it measures what it says (real processes)."""

import pytest

from lightstage.tools.bench.capture import run

pytestmark = pytest.mark.slow


def test_the_capture_benchmark_measures_a_real_graph(run_dir):
    r = run(1, 32, exposure_s=0.1, settle_s=0.01, readout_s=0.005, sessions=1, timeout_s=120)  # the bench default
    assert r["steps"] == 14 and r["drops"] == {"reliable": 0, "latest": 0} and r["late_frames"] == 0
    # a step can never be shorter than the simulated hardware (the sensor sleeps until its exposure ends)
    assert r["hardware_ms"] == 115.0 and r["step_period_ms"] >= r["hardware_ms"]
    assert 0 < r["added_ms_mean"] < 50  # generous: the machine may be busy with other tests
    parts = r["camera_side_ms"] + r["light_side_ms"] + r["first_exposure_late_ms"]
    assert abs(parts + r["camera_spread_ms"] - r["added_ms_mean"]) < 0.05  # the split adds up
    slow = r["slowest_step"]  # and so does the slowest step's, which is no faster than the mean or the p95
    assert slow["added_ms"] == r["added_ms_max"] >= r["added_ms_p95"] and 0 <= slow["step"] < 13
    assert abs(sum(v for k, v in slow.items() if k not in ("step", "added_ms")) - slow["added_ms"]) < 0.05
    # the state is announced as the lights latch, well within the 10 ms they take to settle
    assert 0 <= r["latch_to_state_ms"] < 10 and r["first_exposure_late_ms"] >= 0
    assert r["last_photo_to_maps_s"] is not None and 0 < r["last_photo_to_maps_s"] < 60
    # the maps timed are usable ones: the photographs are exposed as at the camera's default exposure, whatever
    # the bench's (at 0.1 s, 64 % of a 4 MP image saturated and no pixel was valid)
    assert r["maps_valid_fraction"] > 0.3, r["maps_valid_fraction"]
    # every node's collections during the measured session, from its own Stats: lights, camera, separator, roughness
    g = r["gc"]
    assert {"lights", "cam0", "separator", "roughness"} <= set(g["per_node"]), g
    assert all(len(v["collections"]) == 3 and min(v["collections"]) >= 0 and v["pauses_over_5_ms"] >= 0
               for v in g["per_node"].values()), g
    assert g["full_collections"] == sum(v["collections"][2] for v in g["per_node"].values())


def test_gc_during_counts_what_each_node_collected_between_two_stats():
    from lightstage.tools.bench.capture import gc_during

    before = {"lights": {"collections": [5, 1, 0], "pauses_over_5_ms": 0, "longest_pause_ms": 1.0},
              "cam0": {"collections": [2, 0, 1], "pauses_over_5_ms": 1, "longest_pause_ms": 30.0}}
    after = {"lights": {"collections": [9, 1, 1], "pauses_over_5_ms": 1, "longest_pause_ms": 40.0},
             "cam0": {"collections": [2, 0, 1], "pauses_over_5_ms": 1, "longest_pause_ms": 30.0},
             "old": {}}  # a node whose Stats carry no collections (an older runtime) is left out
    g = gc_during(before, after)
    assert g["per_node"] == {"lights": {"collections": [4, 0, 1], "pauses_over_5_ms": 1},
                             "cam0": {"collections": [0, 0, 0], "pauses_over_5_ms": 0}}
    assert g["pauses_over_5_ms"] == 1 and g["full_collections"] == 1 and g["longest_pause_ms_since_start"] == 40.0
