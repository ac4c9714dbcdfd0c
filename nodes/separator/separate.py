"""Diffuse/specular separation of one cross/parallel pair (pure, vectorised).

Ideal polarizers: cross = D/2, parallel = D/2 + S, so S = parallel - cross and
D = 2 cross. With a calibrated specular leak e (specular passing the crossed
polarizer) and diffuse leak d (diffuse keeping polarization), the measured
pair is  S_m = (1 - e) S + d D,  D_m = 2 e S + D,  which is inverted exactly:

    S = (S_m - d D_m) / det,   D = ((1 - e) D_m - 2 e S_m) / det,   det = 1 - e - 2 e d.

S stays signed: clamping before the moments are formed biases every ratio.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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


def linear(frame) -> tuple[np.ndarray, float]:
    """(image - black) / (exposure * gain * radiance_scale) as float32, and that divisor."""
    scale = frame.exposure_s * frame.gain * (frame.radiance_scale if frame.radiance_scale > 0 else 1.0)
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
             exposure_rtol: float = 1e-6) -> Separated:
    """Separate a pair of Frame messages."""
    check_pair(cross, parallel, exposure_rtol=exposure_rtol)
    c, scale = linear(cross)
    p, _ = linear(parallel)
    s_m = p
    s_m -= c  # in place: p is ours (a converted copy)
    d_m = c
    d_m *= np.float32(2.0)
    if specular_leak or diffuse_leak:
        e, d = specular_leak, diffuse_leak
        det = 1.0 - e - 2.0 * e * d
        spec = (s_m - np.float32(d) * d_m) * np.float32(1 / det)
        diff = (np.float32(1 - e) * d_m - np.float32(2 * e) * s_m) * np.float32(1 / det)
    else:
        spec, diff = s_m, d_m
    sat = (cross.image >= cross.white_level) | (parallel.image >= parallel.white_level)
    if sat.ndim == 3:
        sat = sat.any(axis=2)
    units = "radiance" if cross.radiance_scale > 0 else "dn_per_s"
    # the sensor model in the separated units; integer pixels add their quantisation step
    noise = dict(cross.noise, dn_per_unit=scale)
    if cross.image.dtype.kind == "u":
        noise["quantization_dn"] = 12 ** -0.5
    return Separated(spec, diff, sat.astype(np.uint8), units, scale, noise)
