"""Spherical gradient patterns: definitions, named sets, per-LED drive levels, decoding.

Every pattern measures one function f of the light direction w = (x, y, z)
(world frame, see :mod:`messages.geometry`) and is *shown* scaled into
[0, 1]: ``P(w) = (f(w) - f_min) / (f_max - f_min)``.

=========  =====================  ================  =======================
id         f(w)                   [f_min, f_max]    shown P(w)
=========  =====================  ================  =======================
full       1                      [0, 1]            1
x, y, z    x, y, z                [-1, 1]           (x + 1) / 2 ...
x_comp...  -x, -y, -z             [-1, 1]           (1 - x) / 2 ...
q0         (3 z^2 - 1) / 2        [-1/2, 1]         z^2
q1         x z                    [-1/2, 1/2]       x z + 1/2
q2         (x^2 - y^2) / 2        [-1/2, 1/2]       (x^2 - y^2 + 1) / 2
q-1        y z                    [-1/2, 1/2]       y z + 1/2
q-2        x y                    [-1/2, 1/2]       x y + 1/2
=========  =====================  ================  =======================

(q0..q-2 are the real l = 2 spherical harmonics in Cartesian form, up to
normalisation.) Named sets: ``isotropic`` = full, x, y, z, q0, q1, q2 (7);
``anisotropic`` adds q-1, q-2 (9); ``+complements`` adds x_comp, y_comp,
z_comp, which halve the variance of the first-order moments; ``full`` alone
(polarizer leaks, quick looks). Calibration sequences light one LED at a
time: pattern ``led:K`` drives LED K alone at full scale (no gain
compensation: the gains are what such a sequence measures); set ``olat``
is every LED of the layout, ``full+olat`` puts ``full`` first (a board or a
fixture is found in it). They measure no moments.

A :class:`PatternProgram` compiles a set for a layout and a bit depth:

* drive of LED k in pattern p: ``P_p(w_k) * (a_k / g_k) * s``, with a_k the
  LED's solid angle, g_k its gain and s the one scale (for all patterns) that
  puts the brightest LED of ``full`` at 1; then quantised to 8 or 16 bits.
* what the LEDs then emit, in solid-angle units: ``emission[p, k] =
  level[p, k] / (2**bits - 1) * g_k / s`` (ideally ``P_p(w_k) a_k``).
* the decoder inverts exactly that quantised emission: ``decode`` (moments x
  patterns) is the least-squares solution of ``decode @ emission ~=
  f(w_k) a_k`` for each moment f, using only the pattern of f, its
  complement and ``full``. With ideal patterns it reduces to the textbook
  ``E[f] = ((f_max - f_min) I[P] + f_min I[full]) / I[full]``.

Reference: Ghosh, Chen, Peers, Wilson, Debevec, "Estimating Specular
Roughness from Polarized Second Order Spherical Gradient Illumination",
SIGGRAPH 2009 poster; Ma et al., EGSR 2007 for the first-order patterns.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .layouts import Layout


@dataclass(frozen=True)
class PatternDef:
    id: str
    order: int
    moment: str  # which moment this pattern measures ("1", "x", ..., "q-2")
    sign: float  # +1, or -1 for complements (f = sign * moment function)
    f_min: float
    f_max: float
    help: str


def _x(w): return w[..., 0]
def _y(w): return w[..., 1]
def _z(w): return w[..., 2]


#: moment name -> function of directions (..., 3) -> (...)
MOMENT_FUNCTIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "1": lambda w: np.ones(w.shape[:-1]),
    "x": _x, "y": _y, "z": _z,
    "q0": lambda w: (3 * _z(w) ** 2 - 1) / 2,
    "q1": lambda w: _x(w) * _z(w),
    "q2": lambda w: (_x(w) ** 2 - _y(w) ** 2) / 2,
    "q-1": lambda w: _y(w) * _z(w),
    "q-2": lambda w: _x(w) * _y(w),
}

CATALOG: dict[str, PatternDef] = {p.id: p for p in [
    PatternDef("full", 0, "1", 1.0, 0.0, 1.0, "all lights at full intensity"),
    PatternDef("x", 1, "x", 1.0, -1.0, 1.0, "first-order gradient (x + 1) / 2"),
    PatternDef("y", 1, "y", 1.0, -1.0, 1.0, "first-order gradient (y + 1) / 2"),
    PatternDef("z", 1, "z", 1.0, -1.0, 1.0, "first-order gradient (z + 1) / 2"),
    PatternDef("x_comp", 1, "x", -1.0, -1.0, 1.0, "complement (1 - x) / 2"),
    PatternDef("y_comp", 1, "y", -1.0, -1.0, 1.0, "complement (1 - y) / 2"),
    PatternDef("z_comp", 1, "z", -1.0, -1.0, 1.0, "complement (1 - z) / 2"),
    PatternDef("q0", 2, "q0", 1.0, -0.5, 1.0, "second order (3z^2 - 1)/2, shown as z^2"),
    PatternDef("q1", 2, "q1", 1.0, -0.5, 0.5, "second order xz, shown as xz + 1/2"),
    PatternDef("q2", 2, "q2", 1.0, -0.5, 0.5, "second order (x^2 - y^2)/2, shown as (x^2 - y^2 + 1)/2"),
    PatternDef("q-1", 2, "q-1", 1.0, -0.5, 0.5, "second order yz, shown as yz + 1/2"),
    PatternDef("q-2", 2, "q-2", 1.0, -0.5, 0.5, "second order xy, shown as xy + 1/2"),
]}

ISOTROPIC = ("full", "x", "y", "z", "q0", "q1", "q2")
ANISOTROPIC = ISOTROPIC + ("q-1", "q-2")
COMPLEMENTS = ("x_comp", "y_comp", "z_comp")
SETS = {
    "full": ("full",),
    "isotropic": ISOTROPIC,
    "anisotropic": ANISOTROPIC,
    "isotropic+complements": ISOTROPIC + COMPLEMENTS,
    "anisotropic+complements": ANISOTROPIC + COMPLEMENTS,
}


class PatternError(ValueError):
    """Unknown pattern id or set, or an unusable combination."""


CALIBRATION_SETS = ("olat", "full+olat")
ALL_SETS = tuple(SETS) + CALIBRATION_SETS


def pattern_set(name: str, n_leds: int | None = None) -> tuple[str, ...]:
    """The patterns of a named set; the calibration sets need the layout's LED count."""
    if name in CALIBRATION_SETS:
        if not n_leds:
            raise PatternError(f"pattern set {name!r} needs the layout's LED count")
        olat = tuple(olat_pattern(k) for k in range(n_leds))
        return olat if name == "olat" else ("full",) + olat
    try:
        return SETS[name]
    except KeyError:
        raise PatternError(f"unknown pattern set {name!r} (known: {', '.join(ALL_SETS)})") from None


def olat_pattern(led: int) -> str:
    return f"led:{led}"


def olat_led(pattern: str) -> int | None:
    """The LED of an ``led:K`` pattern (None for a gradient pattern)."""
    if not pattern.startswith("led:"):
        return None
    k = pattern[4:]
    if not k.isdigit() or len(k) > 6:
        raise PatternError(f"pattern {pattern!r}: an OLAT pattern is led:<index>")
    return int(k)


def check_pattern(pattern: str, n_leds: int) -> None:
    led = olat_led(pattern)
    if led is None:
        if pattern not in CATALOG:
            raise PatternError(f"unknown pattern id {pattern!r} (known: {', '.join(CATALOG)}, led:<index>)")
    elif led >= n_leds:
        raise PatternError(f"pattern {pattern!r}: the layout has LEDs 0..{n_leds - 1}")


def shown_value(pattern: str, directions: np.ndarray) -> np.ndarray:
    """P(w) in [0, 1] of ``pattern`` at ``directions`` (..., 3)."""
    try:
        p = CATALOG[pattern]
    except KeyError:
        raise PatternError(f"unknown pattern id {pattern!r} (known: {', '.join(CATALOG)})") from None
    f = p.sign * MOMENT_FUNCTIONS[p.moment](np.asarray(directions, dtype=np.float64))
    return np.clip((f - p.f_min) / (p.f_max - p.f_min), 0.0, 1.0)


def moments_of(patterns) -> list[str]:
    """Moments a set of patterns can measure, in canonical order (none for a calibration sequence)."""
    if any(olat_led(p) is not None for p in patterns):
        return []
    have = {CATALOG[p].moment for p in patterns}
    if "1" not in have:
        raise PatternError("every pattern set needs 'full' (the normalisation)")
    return [m for m in MOMENT_FUNCTIONS if m in have]


@dataclass(frozen=True)
class PatternProgram:
    """A pattern set compiled for one layout and bit depth (see module docstring)."""

    patterns: tuple[str, ...]
    bit_depth: int
    levels: np.ndarray  # (n_patterns, n_leds) uint8 or uint16: what the hardware is sent
    emission: np.ndarray  # (n_patterns, n_leds) float64: what the LEDs then emit, in sr
    moments: tuple[str, ...]
    decode: np.ndarray  # (n_moments, n_patterns): moments = decode @ photographs
    targets: np.ndarray  # (n_moments, n_leds): f(w_k) a_k, what each decoded moment should equal
    layout_hash: str
    scale: float  # s of the module docstring

    @property
    def hash(self) -> str:
        h = hashlib.sha256(b"lightstage-program/1")
        h.update(self.layout_hash.encode())
        h.update(",".join(self.patterns).encode())
        h.update(self.levels.astype("<u2").tobytes())
        return h.hexdigest()[:16]

    def index(self, pattern: str) -> int:
        return self.patterns.index(pattern)

    def levels_of(self, pattern: str) -> np.ndarray:
        return self.levels[self.index(pattern)]

    def decoder(self, available) -> tuple[list[str], np.ndarray]:
        """The decoder restricted to the patterns in ``available`` (a session that lost some).

        Returns the moments they still measure and the (moments x available)
        matrix, by the same least-squares rule as the full decoder; e.g. with
        ``x_comp`` lost, x is decoded from ``x`` and ``full`` alone.
        """
        avail = [p for p in self.patterns if p in set(available)]
        return _decoder(avail, self.emission[[self.index(p) for p in avail]], self.moments, self.targets)


def compile_program(layout: Layout, patterns, bit_depth: int = 16) -> PatternProgram:
    """Drive levels, emitted pattern and the exact decoder for ``patterns`` on ``layout``."""
    patterns = tuple(patterns)
    for p in patterns:
        check_pattern(p, layout.n)
    if len(set(patterns)) != len(patterns):
        raise PatternError(f"pattern listed twice in {patterns}")
    if bit_depth not in (8, 16):
        raise PatternError(f"bit depth must be 8 or 16, got {bit_depth}")
    moments_of(patterns)  # refuses a gradient set without 'full'
    present = layout.present
    comp = np.where(present, layout.weights / layout.gains, 0.0)
    scale = 1.0 / comp.max()
    full_scale = (1 << bit_depth) - 1
    rows = []
    for p in patterns:
        led = olat_led(p)
        if led is None:
            rows.append(shown_value(p, layout.directions) * present * comp * scale)
        else:
            rows.append(np.eye(layout.n)[led])  # full scale, whatever the LED's gain
    levels = np.rint(np.stack(rows) * full_scale).astype(np.uint8 if bit_depth == 8 else np.uint16)
    return program_from_levels(layout, patterns, levels, bit_depth, scale)


def program_from_levels(layout: Layout, patterns, levels, bit_depth: int, scale: float) -> PatternProgram:
    """The program that sent ``levels`` (at ``scale``) as it decodes on ``layout``.

    What LEDs emit is ``levels / (2**bits - 1) * g_k / s`` with the gains and
    presence of ``layout``: give the layout as measured (a calibrated rig) and
    the decoder inverts what the lights really did, whatever layout the levels
    were compiled for.
    """
    patterns = tuple(patterns)
    levels = np.asarray(levels)
    if levels.shape != (len(patterns), layout.n):
        raise PatternError(f"levels are {levels.shape}, expected ({len(patterns)}, {layout.n})")
    full_scale = (1 << bit_depth) - 1
    emission = levels / full_scale * np.where(layout.present, layout.gains, 0.0) / scale
    return program_from_emission(layout, patterns, emission, bit_depth=bit_depth, levels=levels, scale=scale)


def program_from_emission(layout: Layout, patterns, emission, *, bit_depth: int = 16, levels=None,
                          scale: float = 1.0) -> PatternProgram:
    """A decoder for patterns whose per-LED emission (sr of unit radiance, rows = patterns) is given.

    For a foreign rig that drives its patterns its own way: its manifest gives
    what each LED emitted (levels times measured gains, or measured
    intensities), and the moments are decoded from exactly that emission.
    """
    patterns = tuple(patterns)
    emission = np.asarray(emission, dtype=np.float64)
    if emission.shape != (len(patterns), layout.n):
        raise PatternError(f"emission is {emission.shape}, expected ({len(patterns)}, {layout.n})")
    if not np.all(np.isfinite(emission)) or np.any(emission < 0):
        raise PatternError("emission must be finite and >= 0")
    moments = moments_of(patterns)
    targets = np.stack([MOMENT_FUNCTIONS[m](layout.directions) * layout.weights for m in moments]) if moments \
        else np.zeros((0, layout.n))
    names, decode = _decoder(list(patterns), emission, moments, targets)
    assert names == moments
    if levels is None:  # a foreign rig's: what the levels would be here, for the record
        peak = float(emission.max()) or 1.0
        levels = np.rint(emission / peak * ((1 << bit_depth) - 1)).astype(np.uint8 if bit_depth == 8 else np.uint16)
        scale = 1.0 / peak
    return PatternProgram(patterns, bit_depth, np.asarray(levels), emission, tuple(moments), decode, targets,
                          layout.hash, scale)


def _decoder(patterns: list[str], emission: np.ndarray, moments, targets) -> tuple[list[str], np.ndarray]:
    """Least-squares decoder: for each moment f whose pattern is present, coefficients over
    {its pattern, its complement, full} with coef @ emission ~= f(w_k) a_k."""
    names, rows = [], []
    for i, m in enumerate(moments):
        use = [j for j, p in enumerate(patterns) if p in CATALOG and CATALOG[p].moment in (m, "1")]
        if not any(CATALOG[patterns[j]].moment == m for j in use):
            continue  # the pattern measuring m is not there
        coef, *_ = np.linalg.lstsq(emission[use].T, targets[i], rcond=None)
        row = np.zeros(len(patterns))
        row[use] = coef
        names.append(m)
        rows.append(row)
    return names, np.array(rows).reshape(len(rows), len(patterns))
