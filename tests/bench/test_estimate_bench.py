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
    # the estimate with its photographs and maps in cache (a sample of the rows; of a 64^2 image, all of it)
    # against the floor
    c = row["in_cache"]
    assert c["sample_px"] == 64 * 64 and c["last_level_cache_MB"] > 0 and c["estimate_s_per_MP"] > 0
    floor_s_per_mp = row["floor_1_worker_s"] / row["megapixels"]
    assert abs(c["ratio_1_worker"] / (c["estimate_s_per_MP"] / floor_s_per_mp) - 1) < 0.02


def test_row_sample_is_every_kth_row_seen_through_the_same_rays():
    """The in-cache estimate's sample is the same pixels as the whole image's rows it takes, and its camera sees them
    along the same rays (its K is derived, not the image's), so the estimate there does the image's work."""
    import numpy as np

    from lightstage.messages.geometry import view_vectors
    from lightstage.nodes.camera.sim import SimCamera
    from lightstage.nodes.roughness.estimate import Capture

    h, w = 96, 40
    cam = SimCamera(w, h)
    rng = np.random.default_rng(1)
    cap = Capture({"full": rng.random((h, w), np.float32)}, {"full": rng.random((h, w, 3), np.float32)}, cam.K,
                  cam.pose, saturated=rng.random((h, w)) > 0.5, linearity="nonlinear")
    s = estimate.row_sample(cap, 8)
    k = h // 8
    assert s.shape == (8, w) and s.specular["full"].flags.c_contiguous and s.diffuse["full"].flags.c_contiguous
    taken = [r for r in range(h) if any(np.array_equal(cap.specular["full"][r], row) for row in s.specular["full"])]
    assert len(taken) == 8 and np.all(np.diff(taken) == k)  # every k-th row, centred
    assert taken[0] + taken[-1] in (h - 1, h - 2)
    assert np.array_equal(s.diffuse["full"], cap.diffuse["full"][taken])
    # the per-pixel maps the capture carries are sampled with it, the rest kept
    assert np.array_equal(s.saturated, cap.saturated[taken]) and s.linearity == "nonlinear"
    whole = view_vectors(cap.K, cap.pose, h, w)
    mine = view_vectors(s.K, s.pose, 8, w)
    assert np.allclose(mine, whole[taken], atol=1e-6)
    assert not np.allclose(view_vectors(cap.K, cap.pose, 8, w), whole[taken], atol=1e-3)  # the image's K would not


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
