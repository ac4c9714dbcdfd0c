"""Diffuse/specular separation of one cross/parallel pair (pure, vectorised).

Ideal polarizers: cross = D/2, parallel = D/2 + S, so S = parallel - cross and
D = 2 cross. With a calibrated specular leak e (specular passing the crossed
polarizer) and diffuse leak d (diffuse keeping polarization), the measured
pair is  S_m = (1 - e) S + d D,  D_m = 2 e S + D,  which is inverted exactly:

    S = (S_m - d D_m) / det,   D = ((1 - e) D_m - 2 e S_m) / det,   det = 1 - e - 2 e d.

S stays signed: clamping before the moments are formed biases every ratio.

A light state photographed at several exposures is first merged into one
linear image per polarization (``hdr.py``); :func:`separate_sets` does both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lightstage.messages.colour import any_channel
from lightstage.messages.types import worse_linearity
from . import fused


class PairError(ValueError):
    """A cross/parallel pair that must not be combined (message names the frames)."""


@dataclass
class Separated:
    """One pattern's specular and diffuse: what :func:`separate` gives and the roughness pipeline takes
    (a SeparatedFrame message has the same fields)."""

    specular: np.ndarray  # float32, signed
    diffuse: np.ndarray  # float32
    saturated: np.ndarray | None = None  # uint8, 1 where either photograph clipped
    units: str = "dn_per_s"
    dn_per_unit: float = 1.0
    noise: dict = field(default_factory=dict)  # the sensor model in these units (see SeparatedFrame.noise)
    exposure_scale: np.ndarray | None = None  # HDR merges: DN per unit per pixel (see SeparatedFrame)
    linearity: str = "linear"


def _scale(frame) -> float:
    """DN per linear unit: exposure * gain * radiance_scale (1 when uncalibrated)."""
    return frame.exposure_s * frame.gain * (frame.radiance_scale if frame.radiance_scale > 0 else 1.0)


def linear(frame) -> tuple[np.ndarray, float]:
    """(image - black) / (exposure * gain * radiance_scale) as float32, and that divisor."""
    scale = _scale(frame)
    img = frame.image.astype(np.float32)
    img -= np.float32(frame.black_level)
    img *= np.float32(1.0 / scale)
    return img, scale


def check_pair(cross, parallel, *, exposure_rtol: float = 1e-6) -> None:
    name = f"{cross.camera}/{cross.pattern} (session {cross.session}, steps {cross.step} and {parallel.step})"
    if cross.session != parallel.session:
        raise PairError(f"{name}: cross is from session {cross.session}, parallel from {parallel.session}")
    if cross.image.shape != parallel.image.shape:
        raise PairError(f"{name}: cross is {cross.image.shape}, parallel {parallel.image.shape}")
    if abs(cross.exposure_s - parallel.exposure_s) > exposure_rtol * max(cross.exposure_s, parallel.exposure_s):
        raise PairError(f"{name}: exposure {cross.exposure_s} s (cross) differs from {parallel.exposure_s} s "
                        f"(parallel)")
    if (cross.radiance_scale > 0) != (parallel.radiance_scale > 0):
        raise PairError(f"{name}: one frame is radiometrically calibrated, the other is not")


def separate(cross, parallel, *, specular_leak: float = 0.0, diffuse_leak: float = 0.0,
             exposure_rtol: float = 1e-6, kernel: str = "fused") -> Separated:
    """Separate a pair of Frame messages.

    ``kernel``: ``"fused"`` (the compiled pass of ``fused.py`` where it is ready and applies, else numpy) or
    ``"numpy"`` (the reference, equal to the bit; ~2x the time in ``tools.bench.separate``).
    """
    if kernel not in ("fused", "numpy"):
        raise ValueError(f"kernel must be 'fused' or 'numpy', got {kernel!r}")
    check_pair(cross, parallel, exposure_rtol=exposure_rtol)
    scale = _scale(cross)
    if scale == _scale(parallel) and cross.black_level == parallel.black_level:
        # S_m = (p - c) / scale (the black levels cancel) and D_m = 2 (c - black) / scale. D_m is linear()'s to
        # the bit; S_m within float32 rounding of it, and the more exact (integer DN below 2^24 subtract exactly
        # in float32). The compiled pass (fused.py) where it is ready, else the same arithmetic in numpy.
        inv = np.float32(1.0 / scale)
        measured = None if kernel == "numpy" else fused.pair(cross.image, parallel.image, cross.white_level,
                                                              parallel.white_level, cross.black_level, inv)
        if measured is None:
            measured = _pair_numpy(cross, parallel, inv)
        out = _unmix(*measured, specular_leak, diffuse_leak)
    else:  # frames scaled apart (another gain, a black level of their own)
        out = separate_linear(linear(cross)[0], linear(parallel)[0], _saturated(cross, parallel),
                              specular_leak=specular_leak, diffuse_leak=diffuse_leak)
    out.units = "radiance" if cross.radiance_scale > 0 else "dn_per_s"
    # the sensor model in the separated units; integer pixels add their quantisation step
    out.noise = dict(cross.noise, dn_per_unit=scale)
    if cross.image.dtype.kind == "u":
        out.noise["quantization_dn"] = 12 ** -0.5
    out.dn_per_unit = scale
    out.linearity = worse_linearity(cross.linearity, parallel.linearity)
    return out


def _saturated(cross, parallel) -> np.ndarray:
    """(h, w) bool: clipped in any channel of either frame."""
    sat = cross.image >= cross.white_level
    sat |= parallel.image >= parallel.white_level
    return any_channel(sat) if sat.ndim == 3 else sat


def _pair_numpy(cross, parallel, inv: np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fused.pair's outputs (S_m, D_m, saturated) in numpy: 4 passes over the pixels and the mask's 3."""
    s_m = np.subtract(parallel.image, cross.image, dtype=np.float32)
    s_m *= inv
    d_m = np.subtract(cross.image, np.float32(cross.black_level), dtype=np.float32)
    d_m *= np.float32(2.0) * inv
    return s_m, d_m, _saturated(cross, parallel)


def separate_sets(cross: list, parallel: list, *, specular_leak: float = 0.0, diffuse_leak: float = 0.0,
                  exposure_rtol: float = 1e-6) -> Separated:
    """Separate the photographs of one pattern: one Frame per polarization, or an HDR set of each."""
    if len(cross) == 1 and len(parallel) == 1:
        return separate(cross[0], parallel[0], specular_leak=specular_leak, diffuse_leak=diffuse_leak,
                        exposure_rtol=exposure_rtol)
    from .hdr import merge_brackets
    c0, p0 = cross[0], parallel[0]
    name = f"{c0.camera}/{c0.pattern} (session {c0.session})"
    if c0.session != p0.session:
        raise PairError(f"{name}: cross is from session {c0.session}, parallel from {p0.session}")
    if (c0.radiance_scale > 0) != (p0.radiance_scale > 0):
        raise PairError(f"{name}: one set is radiometrically calibrated, the other is not")
    mc, mp = merge_brackets(cross), merge_brackets(parallel)
    if mc.image.shape != mp.image.shape:
        raise PairError(f"{name}: cross is {mc.image.shape}, parallel {mp.image.shape}")
    out = separate_linear(mc.image, mp.image, mc.saturated | mp.saturated, specular_leak=specular_leak,
                          diffuse_leak=diffuse_leak)
    out.units = "radiance" if c0.radiance_scale > 0 else "dn_per_s"
    scale = np.minimum(mc.scale, mp.scale)  # S = P - C carries the noise of the noisier of the two
    from .hdr import bracket_scale
    longest = max(bracket_scale(f) for f in cross)
    out.noise = dict(c0.noise, dn_per_unit=longest)
    if c0.image.dtype.kind == "u":
        out.noise["quantization_dn"] = 12 ** -0.5
    out.dn_per_unit = longest
    out.exposure_scale = scale
    out.linearity = worse_linearity(*[f.linearity for f in (*cross, *parallel)])
    return out


def separate_linear(c: np.ndarray, p: np.ndarray, saturated: np.ndarray, *, specular_leak: float = 0.0,
                    diffuse_leak: float = 0.0) -> Separated:
    """S and D from linear cross and parallel images (float32, consumed: the result may reuse them)."""
    s_m = p
    s_m -= c  # in place: p is ours (a converted copy)
    d_m = c
    d_m *= np.float32(2.0)
    return _unmix(s_m, d_m, saturated, specular_leak, diffuse_leak)


def _unmix(s_m: np.ndarray, d_m: np.ndarray, saturated: np.ndarray, specular_leak: float,
           diffuse_leak: float) -> Separated:
    """S and D from the measured S_m = P - C and D_m = 2 C (consumed: the result may reuse them)."""
    if specular_leak or diffuse_leak:
        e, d = specular_leak, diffuse_leak
        det = 1.0 - e - 2.0 * e * d
        spec = (s_m - np.float32(d) * d_m) * np.float32(1 / det)
        diff = (np.float32(1 - e) * d_m - np.float32(2 * e) * s_m) * np.float32(1 / det)
    else:
        spec, diff = s_m, d_m
    return Separated(spec, diff, saturated.astype(np.uint8, copy=False))
