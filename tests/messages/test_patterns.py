import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import (CATALOG, MOMENT_FUNCTIONS, PatternError, SETS, compile_program, pattern_set,
                               shown_value)

RNG = np.random.default_rng(0)
DIRS = RNG.normal(size=(2000, 3))
DIRS /= np.linalg.norm(DIRS, axis=1, keepdims=True)


def test_sets():
    assert len(pattern_set("isotropic")) == 7 and len(pattern_set("anisotropic")) == 9
    assert len(pattern_set("isotropic+complements")) == 10 and len(pattern_set("anisotropic+complements")) == 12
    with pytest.raises(PatternError, match="unknown pattern set 'iso'"):
        pattern_set("iso")


@pytest.mark.parametrize("pid, expect", [
    ("full", lambda x, y, z: np.ones_like(x)),
    ("x", lambda x, y, z: (x + 1) / 2), ("z_comp", lambda x, y, z: (1 - z) / 2),
    ("q0", lambda x, y, z: z * z), ("q1", lambda x, y, z: x * z + 0.5),
    ("q2", lambda x, y, z: (x * x - y * y + 1) / 2), ("q-1", lambda x, y, z: y * z + 0.5),
    ("q-2", lambda x, y, z: x * y + 0.5),
])
def test_shown_patterns_are_the_documented_scalings(pid, expect):
    got = shown_value(pid, DIRS)
    assert np.allclose(got, expect(*DIRS.T))
    assert got.min() >= 0 and got.max() <= 1


def test_shown_value_decodes_to_the_moment_function():
    for pid, p in CATALOG.items():
        f = p.sign * MOMENT_FUNCTIONS[p.moment](DIRS)
        assert np.allclose((p.f_max - p.f_min) * shown_value(pid, DIRS) + p.f_min, f)


def test_drive_levels_compensate_solid_angle_and_gain():
    lay = even_layout()
    gains = 1 + 0.2 * RNG.random(lay.n)
    lay = lay.with_gains(gains)
    prog = compile_program(lay, SETS["isotropic"], 16)
    full = prog.levels_of("full").astype(float)
    assert prog.levels.dtype == np.uint16 and full.max() == 65535
    # drive = weight / gain, scaled so the brightest LED is at full scale
    expect = (lay.weights / lay.gains) / (lay.weights / lay.gains).max() * 65535
    assert np.allclose(full, expect, atol=0.5)
    # what the LEDs emit is P(w_k) * a_k, up to half a step
    for pid in prog.patterns:
        ideal = shown_value(pid, lay.directions) * lay.weights
        assert np.allclose(prog.emission[prog.index(pid)], ideal, atol=lay.gains.max() / prog.scale / 65535)


@pytest.mark.parametrize("bits", [8, 16])
def test_decoder_inverts_the_quantised_pattern(bits):
    lay = even_layout()
    prog = compile_program(lay, SETS["anisotropic+complements"], bits)
    assert prog.levels.dtype == (np.uint8 if bits == 8 else np.uint16)
    recon = prog.decode @ prog.emission
    err = np.abs(recon - prog.targets).max() / lay.weights.max()
    # least squares over the LEDs: the residual is the quantisation, a fraction of one step
    assert err < 2.0 / (1 << bits), err
    # photographs of any reflectance decode to its moments, to the same precision
    R = RNG.random((5, lay.n))
    photos = prog.emission @ R.T
    moments = prog.decode @ photos
    exact = prog.targets @ R.T
    assert np.allclose(moments, exact, atol=4.0 / (1 << bits) * exact[0].max())


def test_decoder_on_a_subset_of_patterns():
    lay = even_layout()
    prog = compile_program(lay, SETS["isotropic+complements"], 16)
    names, dec = prog.decoder([p for p in prog.patterns if p not in ("x_comp", "q2")])
    assert "q2" not in names and "x" in names
    assert dec.shape == (len(names), len(prog.patterns) - 2)
    R = RNG.random(lay.n)
    avail = [p for p in prog.patterns if p not in ("x_comp", "q2")]
    photos = np.array([prog.emission[prog.index(p)] @ R for p in avail])
    got = dict(zip(names, dec @ photos))
    assert got["x"] == pytest.approx(prog.targets[prog.moments.index("x")] @ R, rel=1e-4)


def test_program_errors_and_hash():
    lay = even_layout()
    with pytest.raises(PatternError, match="unknown pattern id 'q3'"):
        compile_program(lay, ["full", "q3"])
    with pytest.raises(PatternError, match="needs 'full'"):
        compile_program(lay, ["x", "y"])
    with pytest.raises(PatternError, match="bit depth must be 8 or 16"):
        compile_program(lay, ["full"], 12)
    a = compile_program(lay, SETS["isotropic"], 16)
    assert a.hash == compile_program(lay, SETS["isotropic"], 16).hash
    assert a.hash != compile_program(lay, SETS["isotropic"], 8).hash
    assert a.hash != compile_program(even_layout(150), SETS["isotropic"], 16).hash
