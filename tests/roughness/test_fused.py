"""The fused kernel (the default) against the numpy path it must reproduce, on every map.

The numpy path computes in float32, the kernel in float64, so they agree
within float32 rounding propagated through each map's formula:

* normals, albedos, coefficients: a few float32 ulps of O(1) values (atol 1e-5, rtol 1e-4);
* sigma and what is read at it: sigma^2 = (1 - k) / 3 loses digits to cancellation; an
  error of one float32 ulp of k (6e-8) in sigma = sqrt(sigma^2) is at most sqrt(2e-8) = 1.4e-4
  (as sigma -> 0), so atol 2e-4 there; the same for the view angle in degrees (the
  off-specular correction is read at sigma) and the table values read at sigma;
* tangent: see below (an eigenvector: its error grows as the lobe gets round);
* lobe_tail = (g - g_B) / gap with g = (1 - |E[w]|) / sigma^2: a float32 ulp of |E[w]| over the
  smallest sigma^2 where the tail is defined (gap > 0.01, sigma^2 ~ 1e-4) is ~6e-4, so atol 1e-3;
* confidence: its noise factor 1 / (1 + (p / 0.1)^2) with p ~ 1 / sigma^2 moves by at most
  conf (1 - conf) 2 d(sigma^2) / sigma^2 <= 2e-8 / sigma^2 / 2, ~1e-4 at sigma^2 = 1e-4 and
  less where the factor is not already ~0: atol 1e-3.

A pixel that sits on a flag's threshold (below_resolution, the tail margins) can fall
on either side of it in the two paths, and then its later values differ for a
reason, not by rounding, as can one whose sigma sits on the table's edge (inside
for one path, NaN for the other): such pixels must be rare (<= 0.05 %, and at most
2 in a small image); every other pixel agrees on every map within the tolerances.
"""

import numpy as np
import pytest

from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness import fused
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.tools.validation.renderer import Sensor, expose
from tests.roughness.conftest import LAYOUT

SIGMA_LIKE = {"sigma", "sigma1", "sigma2", "beckmann_m", "beckmann_m1", "beckmann_m2", "ggx_alpha", "m_uncertainty",
              "view_angle", "lobe_tail_uncertainty"}
ATOL = {"lobe_tail": 1e-3, "confidence": 1e-3, **{k: 2e-4 for k in SIGMA_LIKE}}


def assert_same_maps(ref: dict, got: dict) -> None:
    assert set(ref) == set(got)
    for k in ref:
        assert ref[k].shape == got[k].shape and ref[k].dtype == got[k].dtype, k
    off = ref["flags"] != got["flags"]  # pixels on a threshold, and which maps disagree elsewhere
    why = {"flags": int(np.count_nonzero(off))}
    for k in ref:
        a, b = ref[k].astype(np.float64), got[k].astype(np.float64)
        if k == "tangent":
            # an axis (sign arbitrary): an error d in the covariance turns it by ~d / (sigma2^2 - sigma1^2); d is
            # ~16 float32 ulps of the O(1) moments it comes from (1e-6), so a round lobe's axis may point anywhere
            angle = np.arcsin(np.clip(np.linalg.norm(np.cross(a, b), axis=-1), 0, 1))  # arccos of ~1 is imprecise
            gap = ref["sigma2"].astype(np.float64) ** 2 - ref["sigma1"].astype(np.float64) ** 2
            bad = np.isfinite(angle) & (angle > 1e-6 / np.maximum(gap, 1e-12) + 1e-5)
        else:
            tol = ATOL.get(k, 1e-5) + 1e-4 * np.abs(a)
            bad = (np.isnan(a) != np.isnan(b)) | (np.abs(a - b) > tol) | ((a == b) == False) & np.isinf(a)  # noqa: E712
            bad = bad.any(-1) if bad.ndim == 3 else bad
        why[k] = int(np.count_nonzero(bad & ~off))
        off |= bad
    # a pixel on a threshold (a flag's, the table's edge where the lookup turns NaN) may land on either side
    assert np.count_nonzero(off) <= max(2, 5e-4 * off.size), f"pixels that differ, by map: {why}"


def both(cap, prog, lut, **kw):
    return estimate_maps(cap, prog, lut, kernel="numpy", **kw).maps, estimate_maps(cap, prog, lut, **kw).maps


@pytest.fixture(scope="module")
def chart(iso):
    prog, lut = iso
    sc = make_scene("chart", SimCamera(128, 128))
    D, S = render_patterns(sc, LAYOUT, prog)
    return sc, prog, lut, D, S


def capture_of(sc, prog, D, S, **kw):
    return Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                   sc.camera.K, sc.camera.pose, **kw)


def test_isotropic_with_sensor_noise_saturation_and_hdr_scale(chart):
    sc, prog, lut, D, S = chart
    S2, Dm, model, scale, saturated = expose(S, D.mean(-1), Sensor(noise=0.02), full_index=prog.index("full"),
                                             groups=sc.segment, seed=1)
    D2 = (D * (Dm / np.maximum(D.mean(-1), 1e-30))[..., None]).astype(np.float32)
    cap = capture_of(sc, prog, D2, S2.astype(np.float32), noise=model, scale_map=scale, saturated=saturated)
    ref, got = both(cap, prog, lut)
    assert np.count_nonzero(ref["flags"] & 4) > 100  # the noise model was exercised (low_signal somewhere)
    assert_same_maps(ref, got)
    # and with one DN-per-unit for the whole image (no HDR scale map)
    cap.scale_map = None
    cap.noise = dict(model, dn_per_unit=float(np.median(scale)))
    assert_same_maps(*both(cap, prog, lut))


def test_anisotropic_set(aniso):
    prog, lut = aniso
    sc = make_scene("chart", SimCamera(128, 128))
    D, S = render_patterns(sc, LAYOUT, prog)
    ref, got = both(capture_of(sc, prog, D, S), prog, lut)
    assert "tangent" in got and np.isfinite(got["beckmann_m1"]).any()
    assert_same_maps(ref, got)


@pytest.mark.parametrize("lost", ["q2", "y", "x_y_z_q0_q1_q2"])
def test_missing_patterns(chart, lost):
    sc, prog, lut, D, S = chart
    gone = set(lost.split("_"))
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns) if p not in gone},
                  {p: D[i] for i, p in enumerate(prog.patterns) if p not in gone}, sc.camera.K, sc.camera.pose)
    assert_same_maps(*both(cap, prog, lut))


def test_anisotropic_set_without_a_second_order_pattern(aniso):
    """Found here: the numpy path raised KeyError 'q-1' (the five-pattern tables need all five moments)."""
    prog, lut = aniso
    sc = make_scene("sphere", SimCamera(32, 32))
    D, S = render_patterns(sc, LAYOUT, prog)
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns) if p != "q-1"},
                  {p: D[i] for i, p in enumerate(prog.patterns) if p != "q-1"}, sc.camera.K, sc.camera.pose)
    res = estimate_maps(cap, prog, lut)
    assert res.missing == ["q-1"] and {"sigma", "beckmann_m", "tangent"} <= set(res.omitted)
    assert np.isfinite(res.maps["specular_normal"]).any()
    assert_same_maps(estimate_maps(cap, prog, lut, kernel="numpy").maps, res.maps)


@pytest.mark.parametrize("lost", ["", "y"])
def test_the_diffuse_photographs_the_kernel_does_not_read_change_no_map(chart, lost):
    """``fused.diffuse_read`` is what the kernel reads of the diffuse photographs (and what the estimation
    benchmark's floor reads): the second-order ones, and without a full set of first-order patterns every one but
    the full pattern's, can be NaN and every map stays the same to the bit."""
    sc, prog, lut, D, S = chart
    kept = [p for p in prog.patterns if p != lost]
    names, decode = prog.decoder(kept)
    read = dict(zip(kept, fused.diffuse_read(decode, names).astype(bool)))
    unread = [p for p in kept if not read[p]]
    assert unread == (["q0", "q1", "q2"] if not lost else [p for p in kept if p != "full"])
    diffuse = {p: D[prog.index(p)] for p in kept}
    cap = Capture({p: S[prog.index(p)] for p in kept}, diffuse, sc.camera.K, sc.camera.pose)
    ref = estimate_maps(cap, prog, lut).maps
    cap.diffuse = {p: np.full_like(a, np.nan) if p in unread else a for p, a in diffuse.items()}
    got = estimate_maps(cap, prog, lut).maps
    for k in ref:
        assert ref[k].tobytes() == got[k].tobytes(), k


def test_input_layouts_mono_rgb_strided_read_only_and_other_dtypes(chart):
    """Whatever the photographs' layout, the kernel reads them where they are (or copies the odd one)."""
    sc, prog, lut, D, S = chart
    spec_rgb = {p: np.repeat(S[i][..., None], 3, -1) for i, p in enumerate(prog.patterns)}
    diff_mono = {p: D[i].mean(-1) for i, p in enumerate(prog.patterns)}
    for arr in list(diff_mono.values())[::2]:
        arr.flags.writeable = False  # frames decoded from messages are read-only; mixed with writable ones
    padded = np.zeros((128, 256), np.float32)
    padded[:, ::2] = S[0]
    spec_rgb["full"] = np.repeat(padded[:, ::2][..., None], 3, -1)[:, :, :]  # C-contiguous copy of a view
    spec_rgb["x"] = np.asfortranarray(spec_rgb["x"])  # a layout numba types differently
    diff_mono["y"] = diff_mono["y"].astype(np.float64)  # another dtype: converted
    cap = Capture(spec_rgb, diff_mono, sc.camera.K, sc.camera.pose, distortion=[-0.1, 0.02, 0.001, -0.001],
                  saturated=np.zeros((128, 128), bool))
    ref, got = both(cap, prog, lut)
    assert got["diffuse_albedo"].shape == (128, 128)
    assert_same_maps(ref, got)
    cap.linearity = "nonlinear"
    ref, got = both(cap, prog, lut)
    assert np.all(got["flags"] & 128) and not got["valid"].any()
    assert_same_maps(ref, got)


def test_the_kernels_own_view_vectors_are_numpys_to_the_bit(chart, monkeypatch):
    """Without lens distortion the kernel makes each view vector itself (where there is specular signal); with
    the view vectors of geometry.view_vectors given to it instead, as with distortion, every map is the same."""
    sc, prog, lut, D, S = chart
    cap = capture_of(sc, prog, D, S)
    own = estimate_maps(cap, prog, lut).maps
    prepare, given_to = fused.prepare, []

    def view_vectors_given(*args, **kwargs):
        prepared = prepare(*args, **kwargs)
        assert not fused.needs_view(prepared)
        prepared[fused.PREPARED_MODES][fused.MODE_OWN_RAYS] = 0  # the view vectors given, as with distortion
        given_to.append(fused.needs_view(prepared))
        return prepared

    monkeypatch.setattr(fused, "prepare", view_vectors_given)
    given = estimate_maps(cap, prog, lut).maps
    assert given_to == [True]
    assert np.isfinite(own["specular_normal"]).mean() > 0.3
    for k in own:
        assert own[k].tobytes() == given[k].tobytes(), k


def test_unknown_kernel_is_refused(chart):
    sc, prog, lut, D, S = chart
    with pytest.raises(ValueError, match="kernel must be 'fused' or 'numpy'"):
        estimate_maps(capture_of(sc, prog, D, S), prog, lut, kernel="cuda")


def test_one_compiled_signature_for_every_session():
    """``warm()`` (run by ``make install``) compiles what sessions of any pattern count and layout then use; the
    first estimate of a process makes the kernel ready through it (``fused.load``) and says so as progress stage
    ``kernel``, the later ones do not."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import numpy as np
        from lightstage.messages.layouts import even_layout
        from lightstage.messages.patterns import SETS, compile_program
        from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
        from lightstage.nodes.roughness.estimate import Capture, estimate_maps
        from lightstage.nodes.roughness.fused_kernel import kernel
        from lightstage.nodes.roughness.lut import get_lut
        stages = []
        L = even_layout()
        for name in ("isotropic",):  # the pattern count changes below; the set's method is a value, not a type
            prog = compile_program(L, SETS[name], 16)
            lut = get_lut(prog, L)
            sc = make_scene("sphere", SimCamera(16, 16))
            D, S = render_patterns(sc, L, prog)
            for keep in (prog.patterns, prog.patterns[:4]):
                spec = {p: S[i] for i, p in enumerate(prog.patterns) if p in keep}
                diff = {p: np.ascontiguousarray(D[i][..., 1]) for i, p in enumerate(prog.patterns) if p in keep}
                for a in diff.values():
                    a.flags.writeable = False
                cap = Capture(spec, diff, sc.camera.K, sc.camera.pose, saturated=np.zeros((16, 16), bool),
                              noise={"dn_per_unit": 100.0, "e_per_dn": 2.0}, scale_map=np.full((16, 16), 90.0))
                estimate_maps(cap, prog, lut, progress=lambda stage, done, total: stages.append((stage, done)))
        print([s for s in stages if s[0] != "estimate"], stages.count(("estimate", 1)))
        print(len(kernel.signatures))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    *_, said, signatures = out.stdout.strip().splitlines()
    assert said == "[('kernel', 0), ('kernel', 1)] 2", out.stdout  # kernel once, then two estimates
    assert signatures == "1", out.stdout
