"""The measure-and-fit baseline must be a fair opponent: on noise-free data it recovers the truth."""

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.nodes.camera.sim import SimCamera, make_scene
from lightstage.nodes.camera.sim.render import render_emissions
from lightstage.tools.bench.fit_baseline import angle, fit_pixels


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
