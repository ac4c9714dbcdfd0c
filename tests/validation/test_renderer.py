"""The independent renderer checked on its own: formulas, integration, camera convention, sensor.

It must not share code with the estimator's side (checked on its imports), and
where its model choices coincide with ``messages.brdf`` (V-cavity shadowing,
exact dielectric Fresnel) the two independent implementations must agree; where
they do not (height-correlated Smith), they must differ.
"""

import ast
from pathlib import Path

import numpy as np
import pytest

from lightstage.messages import brdf
from lightstage.messages.geometry import view_vectors
from lightstage.tools.validation import renderer as R

ROOT = Path(__file__).resolve().parents[2]


def _unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _hemisphere(count, seed=0):
    rng = np.random.default_rng(seed)
    d = _unit(rng.normal(size=(count, 3)))
    d[:, 2] = np.abs(d[:, 2])
    return d


def test_the_renderer_imports_nothing_of_the_estimator():
    tree = ast.parse((ROOT / "tools" / "validation" / "renderer.py").read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not {m for m in mods if m.split(".")[0] in ("messages", "nodes", "tools")}, mods


@pytest.mark.parametrize("distribution", ["beckmann", "ggx"])
def test_agrees_with_messages_brdf_where_the_models_coincide(distribution):
    l, v = _hemisphere(20000, 1), _hemisphere(20000, 2)
    mat = R.Material("x", distribution, "vcavity", "exact", 1.5)
    mine = R.specular_cos(mat, l, v, 0.2, 0.2)
    theirs = brdf.specular_cos(l, v, np.array([0.0, 0.0, 1.0]), 0.2, model=distribution, shadowing="vcavity")
    theirs = theirs * brdf.fresnel_dielectric(1.0, 1.5)  # brdf.py normalises F by F(1)
    ok = theirs > 1e-8
    np.testing.assert_allclose(mine[ok], theirs[ok], rtol=1e-9)


def test_height_correlated_smith_is_not_the_tables_separable_one():
    l, v = _hemisphere(20000, 3), _hemisphere(20000, 4)
    mine = R.specular_cos(R.Material("x", "ggx"), l, v, 0.3, 0.3)
    theirs = brdf.specular_cos(l, v, np.array([0.0, 0.0, 1.0]), 0.3, model="ggx") * brdf.fresnel_dielectric(1.0, 1.5)
    ok = theirs > 1e-8
    ratio = mine[ok] / theirs[ok]
    assert np.all(ratio >= 1 - 1e-9)  # G2 = 1 / (1 + L + L) >= 1 / ((1 + L)(1 + L))
    assert np.percentile(ratio, 99) > 1.05


def test_fresnel_limits():
    for eta, f0 in ((1.5, 0.04), (1.33, 0.02006), (2.0, 1 / 9)):
        m = R.Material("x", "ggx", eta=eta)
        assert R.fresnel(m, np.array(1.0)) == pytest.approx(f0, rel=2e-3)
        assert R.fresnel(m, np.array(1e-9)) == pytest.approx(1.0, abs=1e-6)
    gold = R.Material("gold", "ggx", eta=R.GOLD)
    assert R.fresnel(gold, np.array(1.0)) == pytest.approx(gold.f0, rel=1e-12)
    assert 0.7 < gold.f0 < 0.85
    schlick = R.Material("s", "ggx", fresnel="schlick")
    c = np.linspace(0.01, 1, 50)
    exact = R.fresnel(R.Material("e", "ggx"), c)
    assert R.fresnel(schlick, np.array(1.0)) == pytest.approx(0.04)
    assert 0.01 < np.max(np.abs(R.fresnel(schlick, c) - exact)) < 0.05  # close, but not the same curve


@pytest.mark.parametrize("distribution, rough, expected", [
    ("beckmann", 0.15, 1.0),  # P(tan^2 theta_h > 1) = exp(-1 / m^2): nothing
    ("ggx", 0.05, 1 - 0.05 ** 2 / (1 + 0.05 ** 2)),  # GGX: P(tan^2 theta_h > 1) = a^2 / (1 + a^2)
])
def test_a_lossless_surface_reflects_what_its_facets_send_above_the_horizon(distribution, rough, expected):
    """White furnace: F = 1 (a near-perfect conductor), v = n: the directional albedo is the facets' share
    with theta_h < 45 deg (the others reflect below the horizon), masking negligible at this roughness."""
    count = 400000
    i = np.arange(count) + 0.5
    z = i / count  # uniform over the hemisphere's solid angle
    phi = np.pi * (3 - np.sqrt(5)) * i
    l = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    mirror = R.Material("x", distribution, eta=complex(1.0, 1e4))
    albedo = R.specular_cos(mirror, l, np.array([0.0, 0.0, 1.0]), rough, rough).mean() * 2 * np.pi
    assert albedo == pytest.approx(expected, abs=1e-3)


def test_led_discs():
    d = _unit(np.random.default_rng(0).normal(size=(50, 3)))
    s = R.disc_samples(d, 1.0, 12, np.random.default_rng(1))
    ang = np.degrees(np.arccos(np.clip(np.einsum("nsc,nc->ns", s, d), -1, 1)))
    assert s.shape == (50, 12, 3) and np.allclose(np.linalg.norm(s, axis=-1), 1)
    assert ang.max() <= 1.0 + 1e-9
    assert np.degrees(np.arccos(np.clip(np.sum(_unit(s.mean(1)) * d, -1), -1, 1))).max() < 0.1


def test_patch_scene_geometry_and_camera_convention():
    sc = R.patch_scene(R.FAMILY[:2], (0.1, 0.3), ((0, 30), (30, 60)), pixels=128)
    assert np.allclose(sc.view, view_vectors(sc.K, sc.pose, *sc.shape), atol=1e-12)
    theta = np.degrees(np.arccos(np.clip(np.sum(sc.normal * sc.view, -1), -1, 1)))
    np.testing.assert_allclose(theta, sc.theta_deg, atol=1e-6)
    lo = np.array([v[0] for v in sc.views])[sc.view_bin]
    hi = np.array([v[1] for v in sc.views])[sc.view_bin]
    assert np.all((sc.theta_deg >= lo) & (sc.theta_deg < hi))
    assert np.allclose(np.sum(sc.tangent * sc.normal, -1), 0, atol=1e-12)


def test_sensor_noise_is_what_it_says():
    spec = np.full((2, 64, 64), 0.04)
    diff = np.full((2, 64, 64), 0.05)
    S, D, model, scale, sat = R.expose(spec, diff, R.Sensor(noise=0.01), seed=3)
    parallel_dn = (S[0] + D[0] / 2) * scale
    assert np.std(parallel_dn) / np.mean(parallel_dn) == pytest.approx(0.01, rel=0.1)
    assert not sat.any()
    assert np.mean(S[0]) == pytest.approx(0.04, rel=0.01) and np.mean(D[0]) == pytest.approx(0.05, rel=0.01)
    bright = spec.copy()
    bright[:, :4] = 10.0  # far above the 4x headroom of the median
    assert R.expose(bright, diff, R.Sensor(noise=0.01))[4][:4].all()
