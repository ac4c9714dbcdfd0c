"""Acceptance of the reflectance estimator on photographs it did not make (``tools.validation``).

The independent renderer's family (Beckmann and GGX, height-correlated Smith
and V-cavity, exact and Schlick Fresnel at IOR 1.33-2.0, gold, aluminium,
finite LED discs) renders patches of known geometry under the default
156-light layout; ``estimate_maps`` runs on them as the roughness node would.
Bounds are the values measured when this test was written (the README's
table, ``python -m tools.bench.accuracy``) plus a margin for the smaller
patches used here (128 pixels): a regression fails, an improvement passes.
"""

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.tools.validation.measure import angle_deg, measure, render_once, summarise
from lightstage.tools.validation.renderer import FAMILY


@pytest.fixture(scope="module")
def rendered():
    layout = even_layout()
    return layout, render_once(layout, pixels=128)


@pytest.fixture(scope="module")
def clean(rendered):
    layout, photos = rendered
    return summarise(measure(layout, photos=photos))


@pytest.fixture(scope="module")
def noisy(rendered):
    layout, photos = rendered
    return summarise(measure(layout, photos=photos, noise=0.01))


def rows(table, m=None, view=None, distribution=None):
    return [r for r in table if (m is None or np.isclose(r["m"], m)) and (view is None or r["view_deg"][0] == view)
            and (distribution is None or r["distribution"] == distribution)]


def pooled(table, key):
    return sum(r[key] * r["pixels"] for r in table) / sum(r["pixels"] for r in table)


@pytest.mark.parametrize("m, bound", [(0.1, 0.5), (0.2, 0.4), (0.3, 1.0), (0.5, 2.4)])
def test_specular_normal_on_every_model(clean, m, bound):
    """Worst model's median error, view <= 30 deg (measured 0.43, 0.31, 0.84, 1.9 deg: GGX with Schlick's
    Fresnel is the worst; 156 lights limit m = 0.1 to ~0.2-0.4 deg on every model, 350 lights reach 0.1)."""
    worst = max(rows(clean, m, 0), key=lambda r: r["normal_deg"])
    assert worst["normal_deg"] <= bound, worst


def test_the_shift_correction_never_leaves_a_normal_much_worse_than_none(clean):
    """Every (model, m >= 0.1, view bin): no worse than the plain half-vector normal beyond 0.15 deg (the LED
    discretisation's scatter); and for rough lobes, where the shift matters, much better in aggregate."""
    for r in clean:
        if r["m"] >= 0.1:
            assert r["normal_deg"] <= r["normal_uncorrected_deg"] + 0.15, r
    rough = [r for r in clean if r["m"] >= 0.3]
    gain = np.median([r["normal_deg"] / r["normal_uncorrected_deg"] for r in rough])
    assert gain < 0.75, gain  # measured 0.63


@pytest.mark.parametrize("m, bound", [(0.1, 0.085), (0.2, 0.04), (0.3, 0.03), (0.5, 0.09)])
def test_roughness_on_every_model(clean, m, bound):
    """Worst model's median relative error of its own distribution's parameter (Beckmann m, GGX alpha), view
    <= 30 deg; measured 0.071, 0.026, 0.019, 0.071 (GGX: height-correlated Smith is outside the tables)."""
    worst = max(rows(clean, m, 0), key=lambda r: r["m_err"])
    assert worst["m_err"] <= bound, worst


def test_beckmann_lobes_of_any_fresnel_and_shadowing(clean):
    """The Beckmann family's m to <= 1 % at m 0.2-0.3, view <= 30 deg (measured <= 0.9 %)."""
    for m in (0.2, 0.3):
        for r in rows(clean, m, 0, "beckmann"):
            assert r["m_err"] <= 0.015, r


def test_specular_albedo_coefficient_from_water_to_gold(clean):
    """rho_s = F0 of each material (0.02 .. 0.91) at m 0.1-0.3, view <= 30 deg: the Fresnel member the data pick
    carries the lobe integral (measured <= 6.8 %, median 1.6 %)."""
    for m in (0.1, 0.2, 0.3):
        for r in rows(clean, m, 0):
            assert r["albedo_err"] <= 0.08, r
    assert np.median([r["albedo_err"] for r in rows(clean, view=0) if r["m"] >= 0.1]) <= 0.03


def test_validity_and_resolution_flags(clean):
    resolved = [r for r in clean if r["m"] >= 0.1]
    assert pooled(resolved, "valid") >= 0.95  # measured 0.974
    narrow_beckmann = rows(clean, 0.05, distribution="beckmann")
    assert pooled(narrow_beckmann, "low_confidence") >= 0.9  # measured 0.95
    # GGX lobes of alpha 0.05 have an unresolved core but resolved tails: mostly *not* flagged (measured 0.28);
    # the README says so. A change here should be looked at either way.
    assert 0.1 <= pooled(rows(clean, 0.05, distribution="ggx"), "low_confidence") <= 0.6


def test_model_uncertainty_covers_the_roughness_error_of_beckmann_lobes(clean):
    """m_uncertainty (the family's half-range) plus 1 % covers the error of most Beckmann rows with m >= 0.2."""
    sel = [r for r in clean if r["distribution"] == "beckmann" and r["m"] >= 0.2]
    covered = np.mean([r["m_err"] <= r["m_uncertainty_rel"] + 0.01 for r in sel])
    assert covered >= 0.8, covered


def test_lobe_tail_tells_beckmann_from_ggx(clean, noisy):
    rough = [r for r in clean if r["m"] >= 0.2]
    assert pooled(rough, "shape_identified") >= 0.88  # measured 0.92 noise-free
    for dist, bound in (("beckmann", 0.02), ("ggx", 0.06)):  # measured 0.012, 0.044
        assert np.median([r["m_err_shape"] for r in rough if r["distribution"] == dist]) <= bound
    # assuming Beckmann on GGX lobes is what the tail saves you from
    assert np.median([r["m_err_beckmann"] for r in rough if r["distribution"] == "ggx"]) > 0.15
    # at 1 % sensor noise single pixels are near chance, but a uniform patch's median still tells
    rough_noisy = [r for r in noisy if r["m"] >= 0.2]
    assert pooled(rough_noisy, "shape_identified") < 0.7  # measured 0.59: the README says so
    patches = np.mean([(r["lobe_tail"] > 0.5) == (r["distribution"] == "ggx") for r in rough_noisy])
    assert patches >= 0.75, patches  # measured 0.85


def test_more_lights_resolve_narrower_lobes():
    """350 lights: m = 0.1 normals to ~0.1 deg on every model, view <= 30 deg (measured 0.096)."""
    layout = even_layout(350)
    table = summarise(measure(layout, roughness=(0.1,), views=((0, 30),), pixels=128))
    assert max(r["normal_deg"] for r in table) <= 0.13


def test_anisotropic_lobe():
    """Beckmann with height-correlated Smith, m = (0.1, 0.3): tangent, m1, m2 (measured 0.71 deg, 1.3 %, 0.7 %)."""
    got = measure(even_layout(), materials=FAMILY[:1], roughness=(0.1,), views=((0, 20),), anisotropy=3.0,
                  pattern_set="anisotropic", pixels=128)
    mk = got.scene.material >= 0
    assert np.median(angle_deg(got.maps["tangent"][mk], got.scene.tangent[mk], axis=True)) <= 1.0
    assert np.nanmedian(np.abs(got.maps["beckmann_m1"][mk] / 0.1 - 1)) <= 0.03
    assert np.nanmedian(np.abs(got.maps["beckmann_m2"][mk] / 0.3 - 1)) <= 0.03
