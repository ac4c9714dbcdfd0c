"""The accuracy targets of the reflectance core, against simulated ground truth.

Noise-free unless stated, 156-light default layout, 512 x 512 renderings of
the ``chart`` (a grid of spheres, m from 0.03 to 0.6, some anisotropic) and
``sphere`` scenes. Each test states its condition (m range, view angle) as
the target table of the issue does; the medians are over every pixel in the
condition, confident or not, unless the target is about the flags. Bounds
are the measured values (README) with a margin, not the targets: a regression
fails.
"""

import numpy as np
import pytest

from lightstage.nodes.camera.sim import SimCamera, make_scene
from lightstage.nodes.roughness.estimate import FLAGS
from tests.roughness.conftest import simulate


def angle_deg(a, b, axis_only=False):
    """Angle between unit vectors in degrees, accurate near 0 (atan2 of |a x b| and a.b)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.sum(a * b, -1)
    c = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(c, np.abs(d) if axis_only else d))


def isotropic(sim, lo, hi, theta_max):
    sc = sim.scene
    return sc.mask & ~sc.anisotropic & (sc.m1 >= lo - 1e-9) & (sc.m1 <= hi + 1e-9) & (sim.theta <= theta_max)


def test_specular_normal(chart_iso):
    sel = isotropic(chart_iso, 0.1, 0.3, 45)
    err = angle_deg(chart_iso.maps["specular_normal"][sel], chart_iso.scene.normal[sel])
    assert sel.sum() > 5000
    assert np.median(err) <= 0.2, np.median(err)  # target 0.5; measured 0.143


def test_beckmann_m_after_the_lut(chart_iso):
    sel = isotropic(chart_iso, 0.1, 0.5, 60)
    rel = np.abs(chart_iso.maps["beckmann_m"][sel] / chart_iso.scene.m1[sel] - 1)
    assert np.isfinite(rel).mean() > 0.99
    assert np.nanmedian(rel) <= 0.025, np.nanmedian(rel)  # target 0.05; measured 0.017


def test_beckmann_m_with_one_percent_sensor_noise(iso):
    """1 % sensor noise: shot noise of 1 % at each sphere's median parallel full-on pixel, 3 e- read noise,
    12 bits (``tools.validation.renderer.expose``). The chart's diffuse (0.35) dwarfs its specular (0.05), so
    S = parallel - cross carries several times that (the old 10 % target was for 1 % on S itself)."""
    sim = simulate(make_scene("chart", SimCamera(512, 512)), *iso, noise=0.01, seed=11)
    sel = isotropic(sim, 0.2, 1.0, 75)
    rel = np.abs(sim.maps["beckmann_m"][sel] / sim.scene.m1[sel] - 1)
    assert np.nanmedian(rel) <= 0.22, np.nanmedian(rel)  # measured 0.177


def test_specular_albedo_coefficient(chart_iso):
    sel = isotropic(chart_iso, 0.1, 0.5, 75)
    rel = np.abs(chart_iso.maps["specular_albedo_coeff"][sel] / chart_iso.scene.specular_albedo[sel] - 1)
    assert np.nanmedian(rel) <= 0.025, np.nanmedian(rel)  # target 0.03; measured 0.019


def test_diffuse_normal_of_an_unoccluded_lambertian_sphere(iso):
    sim = simulate(make_scene("sphere", SimCamera(256, 256), rho_s=0.0, rho_d=(0.6, 0.5, 0.4)), *iso)
    sel = sim.scene.mask & (sim.theta <= 85)
    err = angle_deg(sim.maps["diffuse_normal"][sel], sim.scene.normal[sel])
    assert np.median(err) <= 1.0, np.median(err)
    albedo = sim.maps["diffuse_albedo"][sel]
    assert np.allclose(np.median(albedo, axis=0), [0.6, 0.5, 0.4], rtol=0.01)


def test_anisotropic_roughness_and_tangent_at_normal_view(chart_aniso):
    sim = chart_aniso
    sc = sim.scene
    sel = sc.anisotropic & np.isclose(sc.m1, 0.1) & np.isclose(sc.m2, 0.3) & (sim.theta <= 20)
    assert sel.sum() > 300
    terr = angle_deg(sim.maps["tangent"][sel], sc.tangent[sel], axis_only=True)
    assert np.median(terr) <= 1.5, np.median(terr)  # target 3 deg; measured 1.15
    m1 = np.abs(sim.maps["beckmann_m1"][sel] / 0.1 - 1)
    m2 = np.abs(sim.maps["beckmann_m2"][sel] / 0.3 - 1)
    # targets 10 %; measured 2.7 %, 1.0 %
    assert np.nanmedian(m1) <= 0.04 and np.nanmedian(m2) <= 0.02, (np.nanmedian(m1), np.nanmedian(m2))


@pytest.mark.parametrize("which", ["chart_iso", "chart_aniso"])
def test_lobes_below_the_lighting_resolution_are_flagged(which, request):
    sim = request.getfixturevalue(which)
    sel = sim.scene.mask & ~sim.scene.anisotropic & (sim.scene.m1 <= 0.05)
    low = sim.maps["confidence"][sel] < 0.5
    assert low.mean() >= 0.95, low.mean()
    assert (sim.maps["valid"][sel] == 0).mean() >= 0.95
    assert (sim.maps["flags"][sel] & FLAGS["below_resolution"] > 0).mean() >= 0.9


def test_resolved_lobes_stay_confident(chart_iso):
    """The flags must not throw away the good pixels either."""
    sel = isotropic(chart_iso, 0.15, 0.6, 45)
    assert chart_iso.maps["valid"][sel].mean() > 0.97


def test_grazing_and_background_flags(chart_iso):
    m = chart_iso.maps
    bg = ~chart_iso.scene.mask
    assert np.all(m["flags"][bg] & FLAGS["no_signal"]) and np.all(m["confidence"][bg] == 0)
    grazing = chart_iso.scene.mask & (chart_iso.theta > 80)
    assert (m["confidence"][grazing] < 0.5).mean() > 0.95
    assert (m["flags"][grazing] & FLAGS["grazing"] > 0).mean() > 0.6  # the others carry other flags
