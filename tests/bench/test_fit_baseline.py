"""The measure-and-fit baseline must be a fair opponent: exact derivatives, the truth on noise-free data, the same
answer as scipy's solver."""

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.nodes.camera.sim import SimCamera, make_scene
from lightstage.nodes.camera.sim.render import render_emissions
from lightstage.tools.bench.fit_baseline import (OlatGeometry, angle, fit_pixels, fit_pixels_scipy, model,
                                                 model_and_jacobian)


def test_fit_recovers_normals_and_roughness_of_resolved_lobes():
    layout = even_layout()
    sc = make_scene("sphere", SimCamera(64, 64), m=0.25, rho_s=0.05)
    rng = np.random.default_rng(0)
    theta = np.degrees(sc.view_angle())
    pick = np.sort(rng.choice(np.flatnonzero((sc.mask & (theta < 60)).ravel()), 40, replace=False))
    keep = np.zeros(sc.mask.size, bool)
    keep[pick] = True
    sc.mask = keep.reshape(sc.mask.shape)
    _, S = render_emissions(sc, layout, np.diag(layout.weights))
    S = S.reshape(layout.n, -1)[:, pick].T
    params, normals, stats = fit_pixels(S, sc.view.reshape(-1, 3)[pick], layout.directions, layout.weights,
                                        batch=20)
    assert stats["failures"] == 0 and stats["function_evaluations"] > 0
    assert np.median(np.abs(np.exp(params[:, 3]) / 0.25 - 1)) < 0.01
    assert np.median(angle(normals, sc.normal.reshape(-1, 3)[pick])) < 0.1
    assert np.median(np.abs(params[:, 0] / 0.05 - 1)) < 0.02


def test_the_analytic_jacobian_is_the_derivative_of_the_model():
    layout = even_layout()
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    geo = OlatGeometry(v, layout.directions, layout.weights)
    x = np.stack([rng.uniform(0.02, 0.9, 200), rng.uniform(0.05, 1.2, 200), rng.uniform(-3, 3, 200),
                  np.log(rng.uniform(0.05, 0.6, 200))], 1)
    x[:20, 0] = 0.0  # at the bound: the derivative in rho_s is the unit lobe, not 0 (the LM got stuck there)
    y, J = model_and_jacobian(x, geo)
    y_ref = model(x, geo.v, geo.a, geo.b, layout.directions, layout.weights)
    assert np.abs(y - y_ref).max() < 1e-12 * y_ref.max()
    for j, h in enumerate((1e-7, 1e-6, 1e-6, 1e-6)):  # central differences: error ~h^2, far below 1e-6
        d = np.zeros(4)
        d[j] = h
        fd = (model(x + d, geo.v, geo.a, geo.b, layout.directions, layout.weights)
              - model(x - d, geo.v, geo.a, geo.b, layout.directions, layout.weights)) / (2 * h)
        assert np.abs(J[..., j] - fd).max() < 1e-6 * np.abs(fd).max(), j


def test_lm_reaches_the_same_fit_as_scipys_least_squares_on_noisy_data():
    layout = even_layout()
    sc = make_scene("sphere", SimCamera(64, 64), m=0.2, rho_s=0.05)
    rng = np.random.default_rng(3)
    pick = np.sort(rng.choice(np.flatnonzero((sc.mask & (np.degrees(sc.view_angle()) < 60)).ravel()), 60,
                              replace=False))
    keep = np.zeros(sc.mask.size, bool)
    keep[pick] = True
    sc.mask = keep.reshape(sc.mask.shape)
    _, S = render_emissions(sc, layout, np.diag(layout.weights))
    S = S.reshape(layout.n, -1)[:, pick].T.astype(np.float64)
    sd = 0.002 * S.max(1)
    S = S + sd[:, None] * rng.standard_normal(S.shape)
    v = sc.view.reshape(-1, 3)[pick]
    lm, n_lm, _ = fit_pixels(S, v, layout.directions, layout.weights, noise_sd=sd)
    sp, n_sp, _ = fit_pixels_scipy(S, v, layout.directions, layout.weights, noise_sd=sd)
    # both minimise the same cost from the same start: the same minimum, to the solvers' tolerances
    assert np.median(np.abs(np.exp(lm[:, 3] - sp[:, 3]) - 1)) < 1e-3
    assert np.median(angle(n_lm, n_sp)) < 0.01
