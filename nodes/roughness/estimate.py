"""Per-pixel reflectance maps from separated gradient photographs, without fitting.

:func:`estimate_maps` is the one code path shared by the roughness node and
``lightstage process``. For each pixel (tile by tile, vectorised):

1. decode the specular photographs into moments (``moments.py``);
2. reflection vector r = E_S[w] / |E_S[w]|; view vector v from K and pose;
3. isotropic sigma from E_S[q0], E_S[q1], E_S[q2];
4. a first normal n0 = normalize(r + v) gives theta_v; the lookup table
   gives Beckmann m, GGX alpha, the lobe integral A and the off-specular shift
   at (sigma, theta_v); the shift corrects the mirror angle and the normal,
   and a second lookup at the corrected theta_v gives the final values;
5. specular albedo coefficient rho_s = S[full] / A; directional specular
   albedo S[full] itself;
6. diffuse normal normalize(E_D[w]) with the layout's discretisation bias
   removed, diffuse albedo D[full] / (the layout's irradiance for that normal);
7. anisotropic sets: covariance about r from all five second-order moments,
   sigma1 <= sigma2, tangent (surface direction of sigma1), m1, m2;
8. flags and a confidence in [0, 1] (see FLAGS).

Missing patterns: whatever can still be computed is (``omitted`` names the
rest): no roughness without q0, q1, q2 (nor, with the five-pattern set's
tables, without q-1 and q-2); no normals without x, y, z; nothing without
``full``.
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from lightstage.messages.geometry import view_vectors
from lightstage.messages.patterns import PatternProgram
from . import fused, moments as mo
from .lut import RoughnessLUT

#: Bits of the ``flags`` map.
FLAGS = {
    "saturated": 1,  # a photograph was clipped: nothing here is trusted
    "no_signal": 2,  # no light came back (background, black)
    "low_signal": 4,  # specular too weak against the noise
    "below_resolution": 8,  # lobe narrower than the LED spacing resolves: sigma aliases, normals snap
    "inconsistent": 16,  # moments disagree with any symmetric lobe, or with every lobe of the tables' family
    "grazing": 32,  # view angle beyond 75 deg: the table and the normal are unreliable
    "out_of_table": 64,  # sigma outside what the table inverts (very rough)
    "nonlinear": 128,  # the photographs were not linear (tone-mapped, gamma): no ratio of them means anything
}
GRAZING_DEG = 75.0

#: What each map means (units, conventions) — written to the JSON sidecar.
LABELS = {
    "specular_albedo": "directional specular albedo S[full] (fraction of a uniform unit-radiance sphere)",
    "specular_albedo_coeff": "Torrance-Sparrow rho_s (specular reflectance at normal incidence), S[full] / A",
    "diffuse_albedo": "Lambert albedo per channel (R, G, B)",
    "specular_normal": "unit normal, world frame (x right, y up, z to the default camera)",
    "diffuse_normal": "unit normal, world frame",
    "sigma": "transverse std of the specular lobe about r (unit-sphere units, ~radians)",
    "beckmann_m": "Beckmann roughness m (RMS slope) from the lookup table",
    "ggx_alpha": "GGX alpha from the lookup table",
    "m_uncertainty": "half-range of Beckmann m over the tables' lobe family (shadowing, Fresnel, IOR)",
    "lobe_tail": "tail shape: 0 Beckmann-like, 1 GGX-like (NaN where the lobe is too narrow to tell)",
    "lobe_tail_uncertainty": "one standard deviation of lobe_tail (LED discretisation and sensor noise)",
    "view_angle": "angle between specular normal and view vector (degrees)",
    "confidence": "0..1, product of the flag and noise factors",
    "valid": "1 where confidence >= 0.5",
    "flags": "bit field: " + ", ".join(f"{v}={k}" for k, v in FLAGS.items()),
    "sigma1": "lobe std along the narrow axis", "sigma2": "lobe std along the wide axis",
    "tangent": "unit surface tangent along which roughness is m1 (axis: sign arbitrary)",
    "beckmann_m1": "anisotropic Beckmann m along the tangent", "beckmann_m2": "along normal x tangent",
}


@dataclass
class Capture:
    """One camera's separated photographs of a session, in linear units.

    ``specular``/``diffuse`` map pattern id -> (h, w) or (h, w, c) float arrays.
    ``noise`` (optional): ``dn_per_unit`` (DN of the raw photographs per unit of
    these images) and what is known of the sensor: ``e_per_dn`` (at the gain
    used), ``read_noise_dn``, ``quantization_dn``; for noise-aware confidence.
    """

    specular: dict[str, np.ndarray]
    diffuse: dict[str, np.ndarray]
    K: np.ndarray
    pose: np.ndarray
    saturated: np.ndarray | None = None
    noise: dict | None = None
    #: HDR merges: DN per unit per pixel (h, w), which replaces ``noise["dn_per_unit"]``
    scale_map: np.ndarray | None = None
    #: the photographs' linearity (messages.types.LINEARITY); ``nonlinear`` flags every pixel
    linearity: str = "linear"
    #: lens distortion (k1, k2, p1, p2[, k3]): view vectors come from undistorted pixel coordinates
    distortion: list | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return next(iter(self.specular.values())).shape[:2]


@dataclass
class MapsResult:
    maps: dict[str, np.ndarray]
    missing: list[str]
    omitted: list[str]
    labels: dict[str, str] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return not self.missing


ROUGHNESS_MOMENTS = ("q0", "q1", "q2")
ANISO_MOMENTS = ("q-1", "q-2")


def estimate_maps(capture: Capture, program: PatternProgram, lut: RoughnessLUT, *, tile_px: int = 65536,
                  workers: int | None = None, min_confidence: float = 0.5,
                  progress: Callable[[str, int, int], None] | None = None, kernel: str = "fused") -> MapsResult:
    """Maps of one camera (see module docstring). Pure function of its inputs.

    Tiles of ``tile_px`` pixels are processed by ``workers`` threads (default:
    the CPU count, at most 4); numpy releases the GIL inside each operation, the
    compiled kernel for its whole tile, and tiles write disjoint rows, so the
    result does not depend on ``workers``.
    ``progress("estimate", tiles_done, tiles)`` is called as tiles finish.
    ``kernel``: ``"fused"`` (one compiled pass per tile, ``fused.py``) or ``"numpy"`` (the reference the
    tests hold the fused kernel to; ~3x slower in ``tools.bench.estimate``, a tile's temporaries in memory).
    """
    if kernel not in ("fused", "numpy"):
        raise ValueError(f"kernel must be 'fused' or 'numpy', got {kernel!r}")
    available = [p for p in program.patterns if p in capture.specular and p in capture.diffuse]
    missing = [p for p in program.patterns if p not in available]
    if "full" not in available:
        raise ValueError("pattern 'full' is missing: no map can be computed without it")
    names, decode = program.decoder(available)
    have = set(names)
    do_normals = {"x", "y", "z"} <= have
    # tables of the five-pattern set invert the sigma of all five second-order moments: without q-1 or q-2 there
    # is no sigma on their scale (a three-pattern sigma would be read against the wrong tables)
    do_rough = do_normals and set(ROUGHNESS_MOMENTS) <= have and (lut.method != "trace" or set(ANISO_MOMENTS) <= have)
    do_aniso = do_rough and set(ANISO_MOMENTS) <= have and lut.aniso_m1 is not None
    h, w = capture.shape
    channels = capture.diffuse["full"].shape[2] if capture.diffuse["full"].ndim == 3 else 1
    out_names = ["specular_albedo", "diffuse_albedo", "confidence", "valid", "flags"]
    if do_normals:
        out_names += ["specular_normal", "diffuse_normal", "view_angle"]
    if do_rough:
        out_names += ["sigma", "beckmann_m", "ggx_alpha", "specular_albedo_coeff", "m_uncertainty", "lobe_tail",
                      "lobe_tail_uncertainty"]
    if do_aniso:
        out_names += ["sigma1", "sigma2", "tangent", "beckmann_m1", "beckmann_m2"]
    all_names = ["specular_albedo", "specular_albedo_coeff", "diffuse_albedo", "specular_normal", "diffuse_normal",
                 "view_angle", "sigma", "beckmann_m", "ggx_alpha", "m_uncertainty", "lobe_tail",
                 "lobe_tail_uncertainty", "confidence", "valid", "flags"]
    if "q-1" in program.moments:
        all_names += ["sigma1", "sigma2", "tangent", "beckmann_m1", "beckmann_m2"]
    omitted = [n for n in all_names if n not in out_names]
    shapes = {"specular_normal": (h, w, 3), "diffuse_normal": (h, w, 3), "tangent": (h, w, 3),
              "diffuse_albedo": (h, w, channels) if channels > 1 else (h, w)}
    maps = {n: np.zeros(shapes.get(n, (h, w)), np.uint8 if n in ("valid", "flags") else np.float32)
            for n in out_names}
    tile_rows = max(1, tile_px // w)  # tiles of ~64 k pixels keep the temporaries in cache
    if kernel == "fused":
        fused.load(progress)
        prepared = fused.prepare(capture, available, decode, names, lut, maps, do_normals=do_normals,
                                 do_rough=do_rough, do_aniso=do_aniso, min_confidence=min_confidence)

    def run(r0: int) -> None:
        rows = slice(r0, min(h, r0 + tile_rows))
        if kernel == "fused":
            view = view_vectors(capture.K, capture.pose, h, w, rows=rows, distortion=capture.distortion,
                                dtype=np.float32) if fused.needs_view(prepared) else None
            fused.estimate_rows(prepared, rows, view)
            return
        # Only a tile of rows is gathered at a time: the inputs are never copied whole.
        spec = np.stack([capture.specular[p][rows] for p in available])
        diff = np.stack([capture.diffuse[p][rows] for p in available])
        # NaN and inf are expected where there is no signal; the flags say so, numpy need not.
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            _estimate_tile(capture, spec, diff, rows, names, decode, lut, maps, do_normals=do_normals,
                           do_rough=do_rough, do_aniso=do_aniso, min_confidence=min_confidence)

    starts = range(0, h, tile_rows)
    finished = itertools.count(1)

    def run_and_count(r0: int) -> None:
        run(r0)
        if progress is not None:
            progress("estimate", next(finished), len(starts))  # count() is atomic under the GIL

    workers = min(4, os.cpu_count() or 1) if workers is None else workers
    if workers <= 1 or len(starts) == 1:
        for r0 in starts:
            run_and_count(r0)
    else:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(run_and_count, starts))
    labels = {k: LABELS[k] for k in maps}
    return MapsResult(maps, missing, omitted, labels)


def _mono(a: np.ndarray) -> np.ndarray:
    """(n, r, w[, c]) -> (n, r, w): the mean over colour channels (specular is white)."""
    if a.ndim == 3:
        return a.astype(np.float32, copy=False)
    out = a[..., 0].astype(np.float32)
    for c in range(1, a.shape[-1]):
        out += a[..., c]
    out *= np.float32(1.0 / a.shape[-1])
    return out


def _flag(flags: np.ndarray, where: np.ndarray, name: str) -> None:
    flags |= where.astype(np.uint8) * np.uint8(FLAGS[name])


def _estimate_tile(cap: Capture, spec, diff, rows, names, decode, lut, maps, *, do_normals, do_rough, do_aniso,
                   min_confidence):
    f32 = np.float32
    S = _mono(spec)
    mS = mo.decode_moments(S, decode, names)
    mD = mo.decode_moments(_mono(diff), decode, names)  # luminance moments, for the diffuse normal
    flags = np.zeros(S.shape[1:], np.uint8)
    conf = np.ones(S.shape[1:], f32)
    s_full = mS["1"]
    maps["specular_albedo"][rows] = s_full
    no_signal = ~(s_full > 0) & ~(mD["1"] > 0)
    _flag(flags, no_signal, "no_signal")
    if cap.saturated is not None:
        _flag(flags, cap.saturated[rows], "saturated")
    if cap.linearity == "nonlinear":
        flags |= np.uint8(FLAGS["nonlinear"])
    low = ~(s_full > 0) & ~no_signal
    noise_rel = None
    if cap.noise and cap.noise.get("dn_per_unit", 0) > 0:
        noise = cap.noise if cap.scale_map is None else dict(cap.noise, dn_per_unit=cap.scale_map[rows])
        noise_rel = _specular_noise(noise, s_full, mD["1"])
        low |= noise_rel > 0.1  # SNR of S[full] below 10
    _flag(flags, low, "low_signal")
    i_full = int(np.flatnonzero(decode[0])[0])  # moment "1" is a multiple of the 'full' photograph
    d_full = diff[i_full].astype(f32) * f32(decode[0, i_full])  # D[full] per channel
    irradiance = None
    if do_normals:
        v = view_vectors(cap.K, cap.pose, *cap.shape, rows=rows, distortion=cap.distortion, dtype=f32)
        E = mo.normalised(mS)
        mu, r = mo.mean_direction(E)
        cos_vr = np.clip(mo.dot(v, r), -1, 1)
        a_meas = np.arccos(cos_vr)  # angle between view and reflection: 2 theta_v for a mirror
        theta = a_meas * f32(0.5)
        nd, irradiance = lut.diffuse_correct(mo.normalize(mo.stack3(mD["x"], mD["y"], mD["z"])))
        maps["diffuse_normal"][rows] = nd
        if do_rough:
            sigma2, resid = lut.estimate_sigma2(E, r, v)
            sigma = np.sqrt(np.maximum(sigma2, 0)).astype(f32)
            # the lobe's tail from the fourth-order difference of first and second moments
            g = (f32(1) - mo.norm(mu)) / np.maximum(sigma2, f32(1e-12))
            g_noise = None if noise_rel is None else f32(1.5) * noise_rel / np.maximum(sigma2, f32(1e-12))
            for names in (SHAPE_TABLES, SHAPE_TABLES + ROUGH_TABLES):
                # look up, correct the mirror angle by the off-specular shift, look up again
                look = lut.lookup(sigma, theta, names)
                tail, tail_unc, shape_w, off_model = _lobe_tail(g, look, g_noise)
                wf = shape_w[..., None]
                integrals = (1 - wf) * look["albedo_f"] + wf * look["albedo_ggx_f"]  # (..., Fresnel members)
                member = _fresnel_member(s_full, integrals, lut.fresnel_f0)
                sh = lut.lookup_members(sigma, theta, SHIFT_TABLES, member)
                shift = (1 - shape_w) * sh["shift_f"] + shape_w * sh["shift_ggx_f"]
                shift_unc = (1 - shape_w) * sh["shift_f_spread"] + shape_w * sh["shift_ggx_f_spread"]
                applied = _shrunk(shift, shift_unc)
                applied = np.where(off_model, f32(0), applied)  # the table's lobes do not fit: no correction
                theta = np.clip((a_meas - applied) * 0.5, 0, np.pi / 2).astype(f32)
            # n: v turned by theta_v towards r, in their plane (e2 is undefined when r = v, then n = v)
            e2 = np.nan_to_num(mo.normalize(r - cos_vr[..., None] * v), nan=0.0)
            n = np.cos(theta)[..., None] * v + np.sin(theta)[..., None] * e2
            maps["sigma"][rows] = sigma
            maps["beckmann_m"][rows] = look["m"]
            maps["ggx_alpha"][rows] = look["alpha"]
            maps["m_uncertainty"][rows] = look["m_spread"]
            maps["lobe_tail"][rows] = tail
            maps["lobe_tail_uncertainty"][rows] = tail_unc
            maps["specular_albedo_coeff"][rows] = s_full / _at_member(integrals, member)
            _flag(flags, off_model, "inconsistent")
            # the family's disagreement about m and the normal lowers the confidence (see MODEL_SCALE)
            m_rel = np.nan_to_num(look["m_spread"] / look["m"], nan=0.0)
            n_deg = np.degrees(np.nan_to_num(shift_unc, nan=0.0)) * 0.5  # the normal turns by half the mirror angle
            conf *= 1.0 / (1.0 + (m_rel / MODEL_SCALE["m_rel"]) ** 2 + (n_deg / MODEL_SCALE["normal_deg"]) ** 2)
            resolved = lut.per_theta("resolved_sigma", theta)
            below = sigma < resolved
            _flag(flags, below, "below_resolution")
            # the residual of a symmetric lobe is ~0; allow the table's limit, plus what noise explains
            limit = lut.resid_limit * np.maximum(sigma2, 1e-12)
            if noise_rel is not None:
                limit = limit + 4.5 * noise_rel  # 3 standard deviations of E[q] ~ 1.5 x the noise
            incons = (sigma2 < 0) | (mo.norm(mu) > 1.0) | (resid > limit)
            _flag(flags, incons, "inconsistent")
            _flag(flags, ~np.isfinite(look["m"]) & ~below, "out_of_table")
            if noise_rel is not None:
                # sigma^2 comes from 1 - k: its relative error grows like dk / (6 sigma^2), dk ~ 1.5 noise
                predicted = 1.5 * noise_rel / np.maximum(6 * sigma2, 1e-6)
                conf *= 1.0 / (1.0 + (predicted / 0.1) ** 2)
            if do_aniso:
                s1, s2, e1 = mo.lobe_covariance(mo.second_moment_tensor(E), r)
                sig1, sig2 = np.sqrt(np.maximum(s1, 0)), np.sqrt(np.maximum(s2, 0))
                m1, m2 = lut.lookup_aniso(sig1, sig2, theta)
                maps["sigma1"][rows], maps["sigma2"][rows] = sig1, sig2
                maps["beckmann_m1"][rows], maps["beckmann_m2"][rows] = m1, m2
                maps["tangent"][rows] = mo.normalize(e1 - mo.dot(e1, n)[..., None] * n)
        else:
            n = mo.half_vector(r, v)
        maps["specular_normal"][rows] = n
        maps["view_angle"][rows] = np.degrees(theta)
        _flag(flags, np.degrees(theta) > GRAZING_DEG, "grazing")
    albedo = d_full if irradiance is None else d_full / (irradiance[..., None] if d_full.ndim == 3 else irradiance)
    maps["diffuse_albedo"][rows] = np.nan_to_num(albedo, nan=0.0)
    for name, factor in SOFT_FLAGS.items():
        conf = np.where(flags & FLAGS[name], conf * f32(factor), conf)
    conf = np.where((flags & HARD_FLAGS) | ~(s_full > 0), f32(0.0), conf)  # no specular: nothing specular is defined
    maps["confidence"][rows] = conf
    maps["flags"][rows] = flags
    maps["valid"][rows] = conf >= min_confidence


#: Tables read per pixel: what picks the lobe's shape and Fresnel member, and its shift (first pass), then
#: also the roughness (second pass, at the corrected view angle).
SHAPE_TABLES = ("albedo_f", "albedo_ggx_f", "tail_beckmann", "tail_ggx", "tail_scatter")
SHIFT_TABLES = ("shift_f", "shift_f_spread", "shift_ggx_f", "shift_ggx_f_spread")  # read at the pixel's member
ROUGH_TABLES = ("m", "alpha", "m_spread")
#: Model uncertainty at which the confidence halves: relative m spread, normal spread (deg).
MODEL_SCALE = {"m_rel": 0.2, "normal_deg": 5.0}
#: How far a lobe's tail may lie outside the family: this many Beckmann-GGX separations, plus 3 standard
#: deviations of what the LED discretisation and the noise scatter it by.
TAIL_MARGIN = 1.0


def _lobe_tail(g, look, g_noise):
    """Shape parameter of the lobe's tail, its std, its weight in [0, 1] between the two families, misfits.

    t = (g - g_Beckmann) / (g_GGX - g_Beckmann) at the pixel's (sigma, theta_v):
    0 for a Beckmann-like tail, 1 for a GGX-like one. NaN where the two families
    are not separated by more than 0.01 (narrow lobes: the signal is below the
    fourth order). Off the model: t further than TAIL_MARGIN outside [0, 1]
    beyond what the discretisation and the noise explain.
    """
    gap = look["tail_ggx"] - look["tail_beckmann"]
    t = np.where(gap > 0.01, (g - look["tail_beckmann"]) / gap, np.nan).astype(g.dtype, copy=False)
    scatter = np.nan_to_num(look["tail_scatter"], nan=0.0)
    if g_noise is not None:
        scatter = np.sqrt(scatter * scatter + g_noise * g_noise)
    spread = (scatter / np.maximum(gap, 0.01)).astype(g.dtype, copy=False)  # one std of t
    margin = TAIL_MARGIN + 3 * spread
    off = (t < -margin) | (t > 1 + margin)
    # the weight of the GGX tables ramps over the middle half only: a Beckmann lobe scattered to t = 0.2 by the
    # LED discretisation keeps Beckmann's shift and integral
    w = np.clip((np.nan_to_num(t, nan=0.0) - 0.25) * 2.0, 0, 1)
    return t, np.where(np.isfinite(t), spread, np.nan), w.astype(g.dtype, copy=False), off


def _fresnel_member(s_full, integrals, f0):
    """Where along the Fresnel members (continuous index in [0, F - 1]) the data put this pixel.

    Member k predicts rho_s = S[full] / A_k; the pixel sits where that equals
    the member's own F0 (linear between the two members that bracket it),
    clamped to the first or last member. So the specular albedo picks the
    Fresnel curve (water, glass, high-index, metal) whose shape then sets the
    off-specular shift and the lobe integral. Requires radiometric scale:
    S[full] of a perfect mirror = 1.
    """
    h = s_full[..., None] / integrals - f0.astype(integrals.dtype)
    h = np.where(np.isfinite(h), h, np.float32(np.inf))  # outside a member's table: treat as below it
    F = h.shape[-1]
    k = np.argmax(h <= 0, axis=-1)  # first member whose F0 the data do not reach
    none = ~np.any(h <= 0, axis=-1)
    lo = np.clip(k - 1, 0, F - 2)
    h0 = np.take_along_axis(h, lo[..., None], -1)[..., 0]
    h1 = np.take_along_axis(h, (lo + 1)[..., None], -1)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(h0 / (h0 - h1), 0, 1)
    c = lo + np.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0)
    c = np.where(k == 0, 0.0, c)
    c = np.where(none, F - 1.0, c)
    return c.astype(np.float32)


def _at_member(table, member):
    """table (..., F) at a continuous member index (...,): linear between neighbours."""
    F = table.shape[-1]
    lo = np.clip(member.astype(np.intp), 0, F - 2)
    w = (member - lo).astype(table.dtype, copy=False)
    a = np.take_along_axis(table, lo[..., None], -1)[..., 0]
    b = np.take_along_axis(table, (lo + 1)[..., None], -1)[..., 0]
    return a + (b - a) * w


def _shrunk(shift, spread):
    """The largest shift correction that helps every member of the family: sign(c) min(|c|, 2 max(|c| - u, 0)).

    The family's shifts span [c - u, c + u]. A correction a moves the normal
    no further from the truth t than the uncorrected one iff a lies between 0
    and 2 t; for every t in the span that allows up to twice the member
    nearest zero (and no more than the centre c). So a lobe anywhere in the
    family is never left worse than the uncorrected half-vector normal; where
    the span straddles zero nothing is applied. 0 where unknown.
    """
    c = np.nan_to_num(shift, nan=0.0)
    u = np.nan_to_num(spread, nan=0.0)
    return (np.sign(c) * np.minimum(np.abs(c), 2 * np.maximum(np.abs(c) - u, 0))).astype(shift.dtype, copy=False)


#: Confidence factors of the soft flags; the hard ones set confidence to 0.
SOFT_FLAGS = {"low_signal": 0.3, "below_resolution": 0.2, "inconsistent": 0.2, "grazing": 0.3, "out_of_table": 0.2}
HARD_FLAGS = np.uint8(FLAGS["saturated"] | FLAGS["no_signal"] | FLAGS["nonlinear"])


def _specular_noise(noise: dict, s_full: np.ndarray, d_full: np.ndarray) -> np.ndarray:
    """Predicted relative noise of S[full] from the sensor model of both photographs.

    In DN, cross = D/2 * k and parallel = (D/2 + S) * k (k = DN per unit); var(S) is
    the sum of the two photographs' variances, each signal / (e/DN) (shot noise,
    when the conversion gain is known) + read^2 + quantisation^2.
    """
    k = noise["dn_per_unit"]  # a number, or (HDR merges) one per pixel
    e = noise.get("e_per_dn", 0.0)
    floor = 2 * (noise.get("read_noise_dn", 0.0) ** 2 + noise.get("quantization_dn", 0.0) ** 2)
    var_dn = np.full_like(s_full, floor)
    if e > 0:
        var_dn += (np.maximum(d_full / 2, 0) * k + np.maximum(d_full / 2 + s_full, 0) * k) / e
    return np.sqrt(var_dn) / (np.abs(s_full) * k)
