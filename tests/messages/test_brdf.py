import numpy as np
import pytest

from lightstage.messages import brdf


def hemisphere(n=400_000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = np.abs(d[:, 2])
    return d, 2 * np.pi / n


@pytest.mark.parametrize("m", [0.1, 0.3, 0.6])
def test_ndfs_are_normalised(m):
    # integral of D(h) cos(theta_h) over the hemisphere = 1
    h, dw = hemisphere()
    assert np.sum(brdf.beckmann_ndf(h[:, 2], m) * h[:, 2]) * dw == pytest.approx(1, abs=0.02)
    assert np.sum(brdf.ggx_ndf(h[:, 2], m) * h[:, 2]) * dw == pytest.approx(1, abs=0.03)
    D = brdf.beckmann_aniso_ndf(h[:, 0], h[:, 1], h[:, 2], m, 1.5 * m)
    assert np.sum(D * h[:, 2]) * dw == pytest.approx(1, abs=0.02)


def test_fresnel():
    assert brdf.fresnel_dielectric(1.0, 1.5) == pytest.approx(0.04)
    assert brdf.fresnel_dielectric(0.0, 1.5) == pytest.approx(1.0)
    assert brdf.fresnel_normalised(1.0) == pytest.approx(1.0)
    c = np.linspace(0.05, 1, 20)
    assert np.all(np.diff(brdf.fresnel_dielectric(c)) < 0)  # falls towards normal incidence


def test_specular_reciprocity_isotropy_and_horizon():
    rng = np.random.default_rng(1)
    n = np.array([0.0, 0.0, 1.0])
    l = rng.normal(size=(500, 3)); l /= np.linalg.norm(l, axis=1, keepdims=True)
    v = rng.normal(size=(500, 3)); v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = brdf.specular_cos(l, v, n, 0.2) / np.clip(l[:, 2], 1e-9, None)
    g = brdf.specular_cos(v, l, n, 0.2) / np.clip(v[:, 2], 1e-9, None)
    both = (l[:, 2] > 0) & (v[:, 2] > 0)
    assert np.allclose(f[both], g[both], rtol=1e-9)
    assert np.all(brdf.specular_cos(l, v, n, 0.2)[~both] == 0)
    t = np.array([1.0, 0.0, 0.0])
    iso = brdf.specular_cos(l, v, n, 0.2)
    aniso = brdf.specular_cos(l, v, n, 0.2, 0.2, tangent=t)
    assert np.allclose(iso, aniso)


def test_anisotropic_lobe_is_wider_along_the_rougher_axis():
    n, t = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    v = n
    a = np.radians(8)
    along_t = np.array([np.sin(a), 0, np.cos(a)])
    along_b = np.array([0, np.sin(a), np.cos(a)])
    # m1 = 0.1 along t (narrow), m2 = 0.3 along b (wide): off-peak light falls off faster along t
    ft = brdf.specular_cos(along_t, v, n, 0.1, 0.3, tangent=t)
    fb = brdf.specular_cos(along_b, v, n, 0.1, 0.3, tangent=t)
    assert ft < fb


def test_reflect():
    assert np.allclose(brdf.reflect(np.array([1.0, 0, 1]) / np.sqrt(2), np.array([0, 0, 1.0])),
                       np.array([-1.0, 0, 1]) / np.sqrt(2))
