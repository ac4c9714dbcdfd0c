"""The simulator is the ground truth of every accuracy test: check it against physics it must obey."""

import numpy as np
import pytest

from lightstage.messages.geometry import look_at_pose, pixel_rays
from lightstage.messages.layouts import even_layout, fibonacci_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, combine_polarization, expose, make_scene, render_olat, render_patterns
from lightstage.nodes.camera.sim.render import render_emissions

LAYOUT = even_layout()
SMALL = SimCamera(96, 96)


@pytest.mark.parametrize("name", ["sphere", "plane", "heightfield", "orange", "chart"])
def test_scene_ground_truth_is_consistent(name):
    sc = make_scene(name, SMALL)
    m = sc.mask
    assert m.sum() > 500
    assert np.allclose(np.linalg.norm(sc.normal[m], axis=-1), 1)
    assert np.allclose(np.linalg.norm(sc.tangent[m], axis=-1), 1)
    assert np.allclose(np.sum(sc.normal[m] * sc.tangent[m], -1), 0, atol=1e-9)
    assert np.all(np.sum(sc.normal[m] * sc.view[m], -1) > -1e-9), "surfaces face the camera"
    assert np.all(sc.m1[m] > 0) and np.all(sc.m2[m] >= sc.m1[m] - 1e-12)


def test_sphere_normals_are_analytic():
    sc = make_scene("sphere", SMALL, radius=1.0)
    m = sc.mask
    assert np.allclose(np.linalg.norm(sc.position[m], axis=-1), 1, atol=1e-9)
    assert np.allclose(sc.position[m], sc.normal[m])
    # the view angle spans 0..90 deg across the disc
    th = np.degrees(sc.view_angle()[m])
    assert th.min() < 5 and th.max() > 80


def test_chart_has_the_documented_roughness_range_and_anisotropy():
    sc = make_scene("chart", SimCamera(256, 256))
    ms = np.unique(sc.m1[sc.mask])
    assert ms.min() == pytest.approx(0.03) and max(np.unique(sc.m2[sc.mask])) == pytest.approx(0.6)
    assert len(np.unique(sc.segment[sc.mask])) == 20, "every sphere of the chart is in view"
    assert sc.anisotropic.sum() > 0


def test_pixel_rays_match_projection():
    cam = SimCamera(64, 48, fov_deg=40, eye=(0.3, 0.2, 3.0))
    rays = pixel_rays(cam.K, cam.pose, cam.height, cam.width)
    X = cam.pose[:3, 3] + 2.5 * rays  # points along the rays project back to their pixels
    R, t = cam.pose[:3, :3], cam.pose[:3, 3]
    Xc = (X - t) @ R
    uv = Xc @ cam.K.T
    uv = uv[..., :2] / uv[..., 2:]
    v, u = np.mgrid[0:48, 0:64]
    assert np.allclose(uv[..., 0], u + 0.5) and np.allclose(uv[..., 1], v + 0.5)


def test_look_at_axes():
    pose = look_at_pose((0, 0, 4))
    assert np.allclose(pose[:3, 2], [0, 0, -1])  # looks down -z
    assert np.allclose(pose[:3, 1], [0, -1, 0])  # image y is down


def test_white_lambertian_sphere_under_full_has_unit_radiance():
    """Under a continuous uniform sphere of unit radiance a white Lambertian surface has radiance 1."""
    dense = fibonacci_layout(4000)
    prog = compile_program(dense, ["full"], 16)
    sc = make_scene("sphere", SMALL, rho_d=(1.0, 1.0, 1.0), rho_s=0.0)
    D, S = render_patterns(sc, dense, prog)
    assert np.allclose(D[0][sc.mask], 1.0, atol=0.01)
    assert np.all(S[0] == 0) and np.all(D[0][~sc.mask] == 0)


def test_patterns_are_linear_combinations_of_olat():
    sc = make_scene("sphere", SimCamera(48, 48), m=0.25)
    prog = compile_program(LAYOUT, SETS["isotropic"], 16)
    D, S = render_patterns(sc, LAYOUT, prog)
    eye = np.eye(LAYOUT.n)
    Do, So = render_emissions(sc, LAYOUT, eye)
    p = prog.index("q1")
    assert np.allclose(S[p], np.tensordot(prog.emission[p], So, axes=(0, 0)), rtol=1e-4, atol=1e-7)
    assert np.allclose(D[p], np.tensordot(prog.emission[p], Do, axes=(0, 0)), rtol=1e-4, atol=1e-7)
    d1, s1 = render_olat(sc, LAYOUT, 17)
    assert np.allclose(s1, So[17] * LAYOUT.weights[17], rtol=1e-5, atol=1e-9)


def test_finite_disc_leds_blur_but_keep_energy():
    sc = make_scene("sphere", SimCamera(48, 48), m=0.3)
    prog = compile_program(LAYOUT, ["full"], 16)
    _, S_point = render_patterns(sc, LAYOUT, prog)
    _, S_disc = render_patterns(sc, LAYOUT, prog, led_radius_deg=3.0)
    inner = sc.mask & (np.degrees(sc.view_angle()) < 60)
    assert np.allclose(S_disc[0][inner], S_point[0][inner], rtol=0.02)


def test_polarization_model():
    D = np.full((2, 2, 3), 0.4)
    S = np.full((2, 2), 0.1)
    cross = combine_polarization(D, S, "cross")
    par = combine_polarization(D, S, "parallel")
    assert np.allclose(par - cross, 0.1) and np.allclose(2 * cross, D)
    cross = combine_polarization(D, S, "cross", specular_leak=0.05, diffuse_leak=0.02)
    par = combine_polarization(D, S, "parallel", specular_leak=0.05, diffuse_leak=0.02)
    assert np.allclose(par - cross, 0.95 * 0.1 + 0.02 * 0.4)
    with pytest.raises(ValueError, match="cross' or 'parallel'"):
        combine_polarization(D, S, "circular")


def test_sensor_model_noise_saturation_and_determinism():
    rad = np.full((200, 200), 0.5)
    kw = dict(exposure_s=0.01, radiance_scale=2e5, black_level=64, bit_depth=16, e_per_dn=2.0, read_noise_dn=3.0)
    a = expose(rad, rng=np.random.default_rng(5), **kw)
    b = expose(rad, rng=np.random.default_rng(5), **kw)
    assert a.dtype == np.uint16 and np.array_equal(a, b)
    signal = 0.5 * 2e5 * 0.01  # 1000 DN
    assert a.mean() == pytest.approx(64 + signal, abs=1.0)
    # variance: shot (signal / (e/DN)) + read^2 + quantisation 1/12
    assert a.astype(float).var() == pytest.approx(signal / 2.0 + 9 + 1 / 12, rel=0.05)
    sat = expose(np.full((4, 4), 100.0), **kw)
    assert np.all(sat == 65535)
    ideal = expose(rad, float_output=True, **kw)
    assert ideal.dtype == np.float32 and np.allclose(ideal, 64 + signal)
    rel = expose(rad, rng=np.random.default_rng(1), relative_noise=0.01, float_output=True,
                 exposure_s=0.01, radiance_scale=2e5)
    assert rel.std() == pytest.approx(0.01 * signal, rel=0.05)


@pytest.mark.parametrize("shape, s, dtype", [((6, 9), 3, np.float32), ((8, 4, 3), 2, np.float32),
                                              ((9, 12, 3), 3, np.float64)])
def test_pixel_mean_gives_numpys_mean_exactly(shape, s, dtype):
    """The supersampled sensor's pixel mean: the same values as numpy's mean over the two ray axes, bit for bit
    (the simulated photographs of every earlier session stay what they were)."""
    from lightstage.nodes.camera.sim.rig import pixel_mean

    rng = np.random.default_rng(7)
    rays = (rng.random(shape) * 10 ** rng.uniform(-3, 3, shape)).astype(dtype)
    h, w = shape[0] // s, shape[1] // s
    want = rays.reshape(h, s, w, s, *shape[2:]).mean(axis=(1, 3))
    got = pixel_mean(rays, s)
    assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("matte_columns", [0, 20])
def test_positioned_lights_match_the_direction_to_each_led_pixel_by_pixel(matte_columns):
    """Lights at positions: the render (matrix products of positions) equals the plain sum over LEDs of
    normalize(P_k - X) and the |P_k - c|^2 / |P_k - X|^2 falloff, on a shiny scene and on one whose left half
    is matte (the render's two paths: a tile of shiny pixels only, and one where only the shiny pixels take
    the whole direction and the matte ones n.l)."""
    import dataclasses

    from lightstage.messages.brdf import ior_from_f0, led_responses
    from lightstage.nodes.camera.sim.render import Lights

    sc = make_scene("sphere", SimCamera(40, 40), m=0.25, rho_s=0.05)
    rho_s = np.where(sc.mask, sc.specular_albedo, 0.05)  # shiny everywhere the render looks (the mask)
    rho_s[:, :matte_columns] = 0.0
    sc = dataclasses.replace(sc, specular_albedo=rho_s)
    rng = np.random.default_rng(3)
    layout = even_layout(24, radius=1.0)
    positions = layout.directions * (1.0 + rng.uniform(-0.05, 0.05, (layout.n, 1)))
    center = (0.01, -0.02, 0.0)
    gains = rng.uniform(0.8, 1.2, (layout.n, 3))
    lights = Lights(positions, center, gains)
    emission = rng.uniform(0.0, 1.0, (2, layout.n))
    D, S = render_emissions(sc, layout, emission, lights=lights)

    m = sc.mask
    X, n = sc.position[m], sc.normal[m]
    rgb = gains / gains.mean(axis=1, keepdims=True)
    D_ref, S_ref = np.zeros((2, len(X), 3)), np.zeros((2, len(X)))
    shiny = rho_s[m] > 0
    for k in range(layout.n):
        vec = positions[k] - X
        dist2 = np.sum(vec * vec, axis=1)
        lk = vec / np.sqrt(dist2)[:, None]
        falloff = np.sum((positions[k] - np.array(center)) ** 2) / dist2
        cos = np.maximum(np.sum(n * lk, axis=1), 0.0)
        _, spec = led_responses(n[shiny], sc.view[m][shiny], sc.tangent[m][shiny], sc.m1[m][shiny],
                                sc.m2[m][shiny], rho_s[m][shiny], lk[shiny][:, None, :],
                                ior=ior_from_f0(rho_s[m][shiny]).astype(np.float32)[:, None], dtype=np.float64)
        for e in range(2):
            D_ref[e] += (emission[e, k] * cos / np.pi * falloff)[:, None] * rgb[k] * sc.diffuse_albedo[m]
            S_ref[e, shiny] += emission[e, k] * spec[:, 0] * falloff[shiny]
    # float32 throughout the render (its responses and products): a few float32 roundings of the values
    assert np.allclose(D[:, m], D_ref, rtol=1e-5, atol=1e-7)
    assert np.allclose(S[:, m], S_ref, rtol=1e-4, atol=1e-6)
    assert np.all(S[:, m][:, ~shiny] == 0) and np.all(D[:, ~m] == 0)


def test_the_orange_is_the_same_whatever_its_dimples_chunk(monkeypatch):
    """The peel is computed in chunks of pixels (memory): chunk edges leave no trace."""
    from lightstage.nodes.camera.sim import scenes

    whole = make_scene("orange", SimCamera(64, 64))
    monkeypatch.setattr(scenes, "DIMPLE_CHUNK", 97)  # many chunks, the last one short
    chunked = make_scene("orange", SimCamera(64, 64))
    assert whole.mask.sum() > 10 * 97
    for field in ("normal", "tangent", "m1", "specular_albedo", "diffuse_albedo"):
        assert np.array_equal(getattr(whole, field), getattr(chunked, field)), field


def test_a_rig_whose_photographs_are_all_kept_lets_its_renderings_go_and_photographs_the_same(monkeypatch):
    """Without noise every photograph is kept; once all of the program's are, the renderings go (memory of a
    4 MP camera), the next session photographs from what was kept, and an exposure not kept is rendered when
    taken, to what the renderings gave within float32 rounding (quantized: at most 1 DN apart)."""
    from lightstage.nodes.camera.sim import render as render_mod, rig as rig_mod
    from lightstage.nodes.camera.sim.rig import SensorParams, SimRig

    monkeypatch.setattr(rig_mod, "_RENDERED", {})
    monkeypatch.setattr(rig_mod, "_PHOTOGRAPHS", {})
    cam, layout = SimCamera(48, 40), even_layout(24)
    patterns = list(SETS["isotropic"])
    sensor = SensorParams(noise=False)
    first = SimRig("s1", "cam0", cam, layout, patterns, 16, {"name": "orange"}, sensor)
    other_exposure = {p: first.photograph(0, 0, p, "parallel", exposure_s=0.01).copy() for p in patterns}
    shots = {}
    for i, p in enumerate(patterns):
        for pol in ("cross", "parallel"):
            assert first.D is not None  # not before every photograph is kept
            shots[(p, pol)] = first.photograph(i, 0, p, pol).copy()
    assert first.D is None and first.S is None

    def no_rendering(*a, **k):
        raise AssertionError("rendered again")

    monkeypatch.setattr(rig_mod, "render_emissions", no_rendering)
    second = SimRig("s2", "cam0", cam, layout, patterns, 16, {"name": "orange"}, sensor)
    assert second.D is None
    for i, p in enumerate(patterns):
        for pol in ("cross", "parallel"):
            assert np.array_equal(second.photograph(i, 0, p, pol), shots[(p, pol)])
    monkeypatch.setattr(rig_mod, "render_emissions", render_mod.render_emissions)
    for key in [k for k in rig_mod._PHOTOGRAPHS if k[4] == 0.01]:  # as if never kept: rendered when taken
        del rig_mod._PHOTOGRAPHS[key]
    for p in patterns:
        again = second.photograph(0, 0, p, "parallel", exposure_s=0.01).astype(int)
        assert np.abs(again - other_exposure[p]).max() <= 1, p


@pytest.mark.parametrize("exposures", [(0.05, 0.01), None])
def test_an_hdr_rig_keeps_its_renderings_until_every_exposure_is_kept(monkeypatch, exposures):
    """An HDR set: each light state at every exposure, all from the renderings (the first session's photographs
    are what they always were); unknown exposures (automatic): the renderings stay."""
    from lightstage.nodes.camera.sim import rig as rig_mod
    from lightstage.nodes.camera.sim.rig import SensorParams, SimRig

    monkeypatch.setattr(rig_mod, "_RENDERED", {})
    monkeypatch.setattr(rig_mod, "_PHOTOGRAPHS", {})
    patterns = list(SETS["isotropic"])
    rig = SimRig("s1", "cam0", SimCamera(32, 24), even_layout(24), patterns, 16, {"name": "orange"},
                 SensorParams(noise=False), exposures=exposures)
    for i, p in enumerate(patterns):
        for pol in ("cross", "parallel"):
            for t in (0.05, 0.01):
                assert rig.D is not None
                rig.photograph(i, 0, p, pol, exposure_s=t)
    assert (rig.D is None) == (exposures is not None)
