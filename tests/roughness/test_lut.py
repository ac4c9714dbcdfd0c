import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.roughness import lut as L


def test_sigma_over_m_falls_with_the_view_angle(iso):
    """The reason for the table: sigma / m is ~1.39 at normal view (method notes) and falls with theta_v."""
    prog, lut = iso
    true_sigma = lut.forward["beckmann_true_sigma"]
    i = int(np.argmin(np.abs(L.ROUGH - 0.1)))
    ratios = [np.mean(true_sigma[list(L.THETA_DEG).index(t), i]) / L.ROUGH[i] for t in (0.0, 30.0, 60.0, 75.0)]
    assert ratios[0] == pytest.approx(1.39, abs=0.06)
    assert all(a > b for a, b in zip(ratios, ratios[1:])), ratios


def test_tables_invert_the_forward_simulation(iso):
    """The base model's own lobes come back within the family's half-range (the table is the family's centre)."""
    prog, lut = iso
    sb = lut.forward["beckmann_sigma"]
    for ti in (0, 6, 9, 12):
        for mi in range(20, 46, 4):  # resolved lobes, m 0.05-0.4
            got = lut.lookup(np.array([np.nanmean(sb[ti, mi])]), np.array([lut.theta[ti]]), ("m", "m_spread"))
            assert abs(got["m"][0] - L.ROUGH[mi]) <= got["m_spread"][0] + 0.01 * L.ROUGH[mi]
            assert got["m_spread"][0] < 0.12 * L.ROUGH[mi]  # the family agrees on m to ~10 %


def test_tables_are_deterministic_and_smooth_in_the_view_angle(iso):
    """A quadrature, not random rotations: the same tables every build, thresholds without jumps."""
    prog, lut = iso
    again = L.build_lut(prog, even_layout())
    assert np.array_equal(again.resolved_sigma, lut.resolved_sigma)
    assert np.array_equal(again.m, lut.m, equal_nan=True)
    upto60 = lut.resolved_sigma[L.THETA_DEG <= 60]
    # the random-rotation tables jumped by 0.07 between neighbouring 5-degree rows; the quadrature's move by <= 0.01
    assert np.max(np.abs(np.diff(upto60))) <= 0.01, np.round(upto60, 3)


def test_lookups_outside_the_table_are_nan(iso):
    _, lut = iso
    out = lut.lookup(np.array([0.9, np.nan]), np.array([0.2, 0.2]))
    assert np.all(np.isnan(out["m"]))


def test_cache_roundtrip_and_keys(iso, private_cache):
    prog, lut = iso
    layout = even_layout()
    again = L.get_lut(prog, layout)  # from disk this time
    assert again.key == lut.key and again.method == lut.method == "shaped"
    s, t = np.linspace(0.1, 0.5, 7), np.linspace(0, 1.2, 7)
    for name in ("m", "alpha", "albedo_integral", "shift"):
        assert np.array_equal(again.lookup(s, t)[name], lut.lookup(s, t)[name], equal_nan=True)
    files = sorted(p.name for p in (private_cache / "lut").glob("*.npz"))
    assert any(prog.hash in f for f in files)
    other = compile_program(even_layout(120), SETS["isotropic"], 16)
    assert other.hash != prog.hash
    with pytest.raises(ValueError, match="compiled for layout"):
        L.get_lut(other, layout)


def test_torn_cache_file_is_rebuilt(iso, private_cache):
    prog, lut = iso
    path = private_cache / "lut" / f"{L.LUT_VERSION}-{lut.key}.npz"
    saved = path.read_bytes()
    path.write_bytes(saved[: len(saved) // 3])
    rebuilt = L.get_lut(prog, even_layout())
    assert np.array_equal(rebuilt.m, lut.m, equal_nan=True)


def test_resolution_threshold_separates_aliased_from_resolved(iso):
    _, lut = iso
    # at normal view the threshold lies between the sigma of m = 0.05 and that of m = 0.15 lobes
    sb = lut.forward["beckmann_sigma"][0]
    m05 = int(np.argmin(np.abs(L.ROUGH - 0.05)))
    m15 = int(np.argmin(np.abs(L.ROUGH - 0.15)))
    assert np.nanpercentile(sb[m05], 95) < lut.resolved_sigma[0] < np.nanmin(sb[m15])


def test_anisotropic_tables(aniso):
    _, lut = aniso
    assert lut.method == "trace" and lut.aniso_m1 is not None
    # an isotropic lobe (sigma1 = sigma2) maps to m1 ~ m2
    m1, m2 = lut.lookup_aniso(np.array([0.26]), np.array([0.262]), np.array([0.0]))
    assert m1[0] == pytest.approx(m2[0], rel=0.03)


def test_family_variants_computed_together_equal_each_computed_alone(iso):
    """The family's members share each view angle's geometry, D G per shadowing and F per curve: computed
    together, every member is bit for bit what it is computed alone (no member takes another's factor)."""
    prog, _ = iso
    layout, rough = even_layout(), L.FAMILY_ROUGH[::6]
    variants = [("vcavity", [("dielectric", 1.5), ("schlick", 3.5)]), ("smith", [("dielectric", 1.5)]),
                ("none", [("flat", 1.5), ("dielectric", 17.0)])]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        together = L._forward_curves(prog, layout, "ggx", 6, rough, variants)
        for (sh, curves), row in zip(variants, together):
            for curve, got in zip(curves, row):
                alone = L._forward_curves(prog, layout, "ggx", 6, rough, [(sh, [curve])])[0][0]
                assert got.keys() == alone.keys()
                for k in got:
                    assert np.array_equal(got[k], alone[k], equal_nan=True), (sh, curve, k)
    assert not np.array_equal(together[0][0]["A"], together[1][0]["A"])  # the shadowings do differ


def _save_three_times(lut, path, errors):
    try:
        for _ in range(3):
            lut.save(path)
    except Exception as exc:  # noqa: BLE001 - reported to the test
        errors.put(repr(exc))


def test_processes_saving_one_table_at_once_neither_fail_nor_tear_it(iso, tmp_path):
    """Processes share the cache (two graphs, a graph and `lightstage process`) and may build one table at the
    same time: with one temporary name for all, 3 of 4 writers failed in a run (FileNotFoundError: another had
    moved the temporary away)."""
    import multiprocessing
    _, lut = iso
    ctx = multiprocessing.get_context("fork")
    errors = ctx.Queue()
    path = tmp_path / "table.npz"
    writers = [ctx.Process(target=_save_three_times, args=(lut, path, errors)) for _ in range(4)]
    for w in writers:
        w.start()
    for w in writers:
        w.join(120)
    assert [w.exitcode for w in writers] == [0] * 4
    assert errors.empty(), errors.get()
    again = L.RoughnessLUT.load(path)
    assert np.array_equal(again.m, lut.m, equal_nan=True)
    assert [p.name for p in tmp_path.iterdir()] == ["table.npz"]  # no temporary left behind
