"""estimate_maps: missing patterns, threads, colour, saturation, noise-aware confidence."""

import numpy as np
import pytest

from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness.estimate import FLAGS, Capture, estimate_maps
from tests.roughness.conftest import LAYOUT


@pytest.fixture(scope="module")
def small(iso):
    prog, lut = iso
    sc = make_scene("sphere", SimCamera(96, 96), m=0.25)
    D, S = render_patterns(sc, LAYOUT, prog)
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                  sc.camera.K, sc.camera.pose)
    return sc, prog, lut, cap


def test_output_contract(small):
    sc, prog, lut, cap = small
    res = estimate_maps(cap, prog, lut)
    m = res.maps
    assert res.complete and not res.missing and "tangent" not in m
    for name in ("specular_albedo", "specular_albedo_coeff", "sigma", "beckmann_m", "ggx_alpha", "confidence"):
        assert m[name].shape == (96, 96) and m[name].dtype == np.float32, name
    for name in ("specular_normal", "diffuse_normal", "diffuse_albedo"):
        assert m[name].shape == (96, 96, 3) and m[name].dtype == np.float32, name
    assert m["valid"].dtype == np.uint8 and m["flags"].dtype == np.uint8
    assert set(m) == set(res.labels)
    ok = m["valid"] == 1
    assert np.allclose(np.linalg.norm(m["specular_normal"][ok], axis=-1), 1, atol=1e-5)


def test_workers_do_not_change_the_result(small):
    sc, prog, lut, cap = small
    a = estimate_maps(cap, prog, lut, workers=1, tile_px=1000).maps
    b = estimate_maps(cap, prog, lut, workers=3, tile_px=1000).maps
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_missing_second_order_pattern_keeps_normals(small):
    sc, prog, lut, cap = small
    part = Capture({k: v for k, v in cap.specular.items() if k != "q2"},
                   {k: v for k, v in cap.diffuse.items() if k != "q2"}, cap.K, cap.pose)
    res = estimate_maps(part, prog, lut)
    assert not res.complete and res.missing == ["q2"]
    assert {"sigma", "beckmann_m", "ggx_alpha", "specular_albedo_coeff"} <= set(res.omitted)
    assert "specular_normal" in res.maps
    full = estimate_maps(cap, prog, lut).maps
    assert np.array_equal(res.maps["diffuse_normal"], full["diffuse_normal"], equal_nan=True)


def test_missing_gradient_and_full(small):
    sc, prog, lut, cap = small
    part = Capture({k: v for k, v in cap.specular.items() if k != "y"},
                   {k: v for k, v in cap.diffuse.items() if k != "y"}, cap.K, cap.pose)
    res = estimate_maps(part, prog, lut)
    assert "specular_normal" in res.omitted and "sigma" in res.omitted
    assert "specular_albedo" in res.maps and "diffuse_albedo" in res.maps
    with pytest.raises(ValueError, match="'full' is missing"):
        estimate_maps(Capture({"x": cap.specular["x"]}, {"x": cap.diffuse["x"]}, cap.K, cap.pose), prog, lut)


def test_mono_diffuse_and_saturation(small):
    sc, prog, lut, cap = small
    mono = Capture(cap.specular, {k: v.mean(-1) for k, v in cap.diffuse.items()}, cap.K, cap.pose,
                   saturated=np.zeros((96, 96), bool))
    mono.saturated[40:50, 40:50] = True
    m = estimate_maps(mono, prog, lut).maps
    assert m["diffuse_albedo"].shape == (96, 96)
    assert np.all(m["flags"][40:50, 40:50] & FLAGS["saturated"]) and np.all(m["confidence"][40:50, 40:50] == 0)


def test_noise_model_lowers_confidence_where_the_specular_is_weak(iso):
    prog, lut = iso
    sc = make_scene("sphere", SimCamera(96, 96), m=0.3, rho_s=0.04)
    D, S = render_patterns(sc, LAYOUT, prog)
    kw = dict(K=sc.camera.K, pose=sc.camera.pose)
    spec = {p: S[i] for i, p in enumerate(prog.patterns)}
    diff = {p: D[i] for i, p in enumerate(prog.patterns)}
    quiet = estimate_maps(Capture(spec, diff, noise={"dn_per_unit": 60000.0, "e_per_dn": 100.0,
                                                     "read_noise_dn": 2.0}, **kw), prog, lut).maps
    noisy = estimate_maps(Capture(spec, diff, noise={"dn_per_unit": 300.0, "e_per_dn": 0.5,
                                                     "read_noise_dn": 8.0}, **kw), prog, lut).maps
    inner = sc.mask & (np.degrees(sc.view_angle()) < 45)
    assert np.median(quiet["confidence"][inner]) > 0.9
    assert np.median(noisy["confidence"][inner]) < 0.5
    assert (noisy["flags"][inner] & FLAGS["low_signal"] > 0).mean() > 0.5


def test_complement_patterns(layout, iso):
    """With complements the first moments use both halves; the maps stay as accurate as without them."""
    from lightstage.messages.patterns import SETS, compile_program
    from lightstage.nodes.roughness.lut import get_lut
    prog = compile_program(layout, SETS["isotropic+complements"], 16)
    lut = get_lut(prog, layout)
    assert lut.method == "shaped"
    sc = make_scene("sphere", SimCamera(96, 96), m=0.25)
    inner = sc.mask & (np.degrees(sc.view_angle()) < 45)
    errors = []
    for program, table in ((prog, lut), iso):
        D, S = render_patterns(sc, LAYOUT, program)
        m = estimate_maps(Capture({p: S[i] for i, p in enumerate(program.patterns)},
                                  {p: D[i] for i, p in enumerate(program.patterns)}, sc.camera.K, sc.camera.pose),
                          program, table).maps
        err = np.degrees(np.arccos(np.clip(np.sum(m["specular_normal"][inner] * sc.normal[inner], -1), -1, 1)))
        errors.append(np.median(err))
        assert np.median(np.abs(m["beckmann_m"][inner] / 0.25 - 1)) < 0.02
    # measured 0.34 deg both ways (the correction applies what the whole lobe family agrees on, see estimate.py)
    assert errors[0] <= errors[1] * 1.05 + 0.01, errors
    assert errors[0] < 0.45
