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
    # the split: what every pixel gets (no specular signal) against the floor, the specular stages per such pixel
    assert row["without_specular_1_worker_s"] > 0 and isinstance(row["specular_stages_ns_per_specular_pixel"], float)
    assert abs(row["without_specular_ratio_1_worker"] / (row["without_specular_1_worker_s"] / row["floor_1_worker_s"])
               - 1) < 0.02
    assert out["target_ratio"] == 2.0 and out["target_peak"] == 1.5 and isinstance(out["meets_target"], bool)


def test_floor_writes_each_map_at_the_dtype_the_estimator_writes():
    """The floor moves the estimator's output bytes, no more: one-byte maps (flags, validity) are written as one
    byte a pixel (written as float32 they were 6 bytes a pixel of the floor's traffic the estimate never moves)."""
    import numpy as np

    from lightstage.nodes.camera.sim import SimCamera
    from lightstage.nodes.roughness.estimate import Capture

    cam = SimCamera(32, 24)
    rng = np.random.default_rng(0)
    spec = {p: rng.random((24, 32), np.float32) for p in ("full", "x")}
    diff = {p: rng.random((24, 32, 3), np.float32) for p in ("full", "x")}
    cap = Capture(spec, diff, cam.K, cam.pose)
    layout = {"flags": ((24, 32), np.dtype(np.uint8)), "diffuse_normal": ((24, 32, 3), np.dtype(np.float32))}
    outs = estimate.floor_pass(cap, layout, tile_px=64)
    assert {k: (v.shape, v.dtype) for k, v in outs.items()} == layout
    # every input pixel read: the float map holds the sum of every photograph's channels
    total = sum(spec.values()) + sum(d.sum(-1) for d in diff.values())
    assert np.allclose(outs["diffuse_normal"][..., 1], total, rtol=1e-5)
