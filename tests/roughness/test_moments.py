"""The moment formulas, checked where they are exact: dense spheres and synthetic tensors."""

import numpy as np
import pytest

from lightstage.messages.layouts import Layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.roughness import moments as mo

N_DENSE = 200_000


def dense_layout(n=N_DENSE) -> Layout:
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y * y)
    az = np.pi * (3 - np.sqrt(5)) * i
    d = np.stack([r * np.sin(az), y, r * np.cos(az)], 1)
    # a Fibonacci sphere's cells are equal in area to O(1/n): no Voronoi needed at this density
    return Layout("dense", d, np.full(n, 4 * np.pi / n), np.ones(n), np.ones(n, bool))


@pytest.fixture(scope="module")
def dense():
    lay = dense_layout()
    return lay, compile_program(lay, SETS["anisotropic"], 16)


def vmf_moments(lay, prog, r, kappa):
    """Decoded moments of the von Mises-Fisher lobe exp(kappa (w.r)) through the program."""
    R = np.exp(kappa * (lay.directions @ r - 1))
    photos = prog.emission @ R
    return mo.normalised(mo.decode_moments(photos[:, None], prog.decode, prog.moments))


def vmf_sigma(kappa):
    # E[w.r] = coth k - 1/k, E[(w.r)^2] = 1 - 2 E[w.r] / k, transverse variance b = (1 - E[(w.r)^2]) / 2
    return np.sqrt((1 / np.tanh(kappa) - 1 / kappa) / kappa)


@pytest.mark.parametrize("kappa", [8.0, 25.0, 60.0, 150.0])
def test_formula_check_sigma_of_symmetric_lobes_on_a_dense_sphere(dense, kappa):
    lay, prog = dense
    rng = np.random.default_rng(int(kappa))
    for _ in range(4):
        r = rng.normal(size=3)
        r /= np.linalg.norm(r)
        E = vmf_moments(lay, prog, r, kappa)
        mu, rr = mo.mean_direction(E)
        assert np.allclose(rr[0], r, atol=1e-4)
        sigma2, resid = mo.isotropic_sigma2(rr, E)
        assert abs(np.sqrt(sigma2[0]) - vmf_sigma(kappa)) < 1e-3
        assert resid[0] < 1e-3  # a symmetric lobe fits the isotropic model
        s1, s2, _ = mo.lobe_covariance(mo.second_moment_tensor(E), rr)
        assert abs(np.sqrt(s1[0]) - vmf_sigma(kappa)) < 1e-3 and abs(np.sqrt(s2[0]) - vmf_sigma(kappa)) < 1e-3
        # the shape-corrected estimator is the plain one when the shape is zero
        fit = mo.ShapedSigma(rr, np.array([[0.0, 0.0, 1.0]]), E)
        assert fit.sigma2(np.zeros(1), np.zeros(1))[0] == pytest.approx(sigma2[0], abs=1e-12)


def test_mean_resultant_of_a_lambertian_lobe_is_two_thirds(dense):
    lay, prog = dense
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    R = np.maximum(lay.directions @ n, 0) / np.pi
    E = mo.normalised(mo.decode_moments((prog.emission @ R)[:, None], prog.decode, prog.moments))
    mu, r = mo.mean_direction(E)
    assert mo.norm(mu)[0] == pytest.approx(2 / 3, abs=1e-4)
    assert np.allclose(r[0], n, atol=1e-5)


def test_second_moment_tensor_roundtrip():
    rng = np.random.default_rng(3)
    w = rng.normal(size=(5000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    weights = rng.random(5000)
    M = (w * weights[:, None]).T @ w / weights.sum()
    x, y, z = w.T
    q = {"q0": (3 * z * z - 1) / 2, "q1": x * z, "q2": (x * x - y * y) / 2, "q-1": y * z, "q-2": x * y}
    E = {k: np.array([np.sum(v * weights) / weights.sum()]) for k, v in q.items()}
    assert np.allclose(mo.second_moment_tensor(E)[0], M)
    assert np.trace(mo.second_moment_tensor(E)[0]) == pytest.approx(1)


def test_lobe_covariance_recovers_axes():
    r = np.array([[0.0, 0.0, 1.0]])
    a = np.radians(30)
    t = np.array([np.cos(a), np.sin(a), 0.0])
    b = np.array([-np.sin(a), np.cos(a), 0.0])
    s1, s2 = 0.01, 0.04
    M = (1 - s1 - s2) * np.outer(r[0], r[0]) + s1 * np.outer(t, t) + s2 * np.outer(b, b)
    v1, v2, e1 = mo.lobe_covariance(M[None], r)
    assert v1[0] == pytest.approx(s1) and v2[0] == pytest.approx(s2)
    assert abs(np.dot(e1[0], t)) == pytest.approx(1)


def test_lobe_shape_decomposition():
    r = np.array([[0.0, 0.0, 1.0]])
    v = np.array([[np.sin(0.6), 0.0, np.cos(0.6)]])
    p, s = mo.incidence_frame(r, v)
    assert np.allclose(p, [[1, 0, 0]]) and np.allclose(s, [[0, 1, 0]])
    # an oblique reflection vector, so the elongation leaks into all three harmonics
    r = mo.normalize(np.array([[0.4, 0.7, 0.5]]))
    v = mo.normalize(np.array([[0.9, 0.1, 0.3]]))
    p, s = mo.incidence_frame(r, v)
    b, d, c = 0.02, 0.005, 0.003
    M = b * np.eye(3) + (1 - 3 * b) * np.outer(r[0], r[0]) + d * (np.outer(p[0], p[0]) - np.outer(s[0], s[0])) \
        + c * (np.outer(r[0], p[0]) + np.outer(p[0], r[0]))
    got = mo.lobe_shape(M[None], r, v)
    assert np.allclose([g[0] for g in got], [b, d, c])
    # and the shaped estimator recovers b from the three isotropic moments alone
    x, y, z = np.eye(3)
    Q = {"q0": np.diag([-0.5, -0.5, 1.0]), "q1": np.array([[0, 0, .5], [0, 0, 0], [.5, 0, 0]]),
         "q2": np.diag([0.5, -0.5, 0.0])}
    E = {k: np.array([np.sum(Qm * M)]) for k, Qm in Q.items()}
    fit = mo.ShapedSigma(r, v, E)
    assert fit.sigma2(np.array([d]), np.array([c]))[0] == pytest.approx(b)
    assert fit.residual(np.array([d]), np.array([c]))[0] == pytest.approx(0, abs=1e-12)
    # the plain estimator is biased by the elongation
    assert abs(mo.isotropic_sigma2(r, E)[0][0] / b - 1) > 0.02


def test_isotropic_denominator_never_vanishes():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(1_000_000, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    q0, q1, q2 = mo.q_of(r)
    qq = q0 ** 2 + q1 ** 2 + q2 ** 2
    assert qq.min() >= 1 / 12 - 1e-9
    assert qq.min() < 1 / 12 * 1.01  # and 1/12 is the bound, not a loose one


@pytest.mark.parametrize("theta_deg, ratio", [(0, 1.39), (60, 1.13)])
def test_sigma_over_m_of_the_plain_estimator_matches_the_method_notes(dense, theta_deg, ratio):
    """Torrance-Sparrow, Beckmann m = 0.1, dense sphere: sigma / m about 1.39 at normal view, 1.13 at 60 deg."""
    from lightstage.messages.brdf import specular_cos
    lay, prog = dense
    t = np.radians(theta_deg)
    n, v = np.array([0.0, 0.0, 1.0]), np.array([np.sin(t), 0.0, np.cos(t)])
    R = specular_cos(lay.directions, v, n, 0.1)
    E = mo.normalised(mo.decode_moments((prog.emission @ R)[:, None], prog.decode, prog.moments))
    _, r = mo.mean_direction(E)
    sigma2, _ = mo.isotropic_sigma2(r, E)
    assert np.sqrt(sigma2[0]) / 0.1 == pytest.approx(ratio, abs=0.03)
