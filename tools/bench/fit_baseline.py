"""Baseline: per-pixel measure-and-fit on OLAT photographs against direct gradient estimation.

    python -m lightstage.tools.bench.fit_baseline [--pixels 1500] [--size 256] [--scenes chart,orange]
        [--compare-scipy] [--no-independent]

The seed's claim is that second-order gradients give roughness directly, with
no per-pixel optimisation. The approach a user would otherwise pick:
photograph the subject one light at a time (OLAT, both polarizations: two
photographs per LED, 312 for 156 LEDs), separate the specular, and fit the
same Torrance-Sparrow/Beckmann model per pixel.

The fit: unknowns rho_s, the normal (two angles about the view vector) and
log m per pixel; residuals the 156 specular OLAT values relative to the
pixel's peak; a batched Levenberg-Marquardt in numpy (:func:`fit_pixels`: at
most 40 iterations, the analytic Jacobian of :func:`model_and_jacobian`,
every pixel's 4 x 4 normal equations solved at once, per-pixel damping,
converged pixels leave the batch). Start: the brightest LED's half vector as
normal, m = 0.2, rho_s matched to the peak (what a fit without the direct
method would have). ``--compare-scipy`` also runs the first baseline,
scipy's ``least_squares`` with a block-sparse finite-difference Jacobian
(:func:`fit_pixels_scipy`), on the same pixels: the same minimum, 6-30x the
time. Failures (rho_s or m at a bound, or a residual the noise does not
explain: on the independent renderer's photographs that is also the model
not fitting the material) are counted.

Both methods see the same scene, with and without 1 % image noise: Gaussian,
of the same absolute std in every photograph of a pixel, 1 % of that pixel's
specular signal under the full pattern -- a camera with a fixed noise floor,
so a photograph lit by one LED is much noisier, relatively, than one lit by
a gradient over all of them. Scenes: the simulator's (the fit's own model)
and the independent renderer's patches (``tools.validation.renderer``: eight
materials whose lobes neither method assumes). Times count *object* pixels
on both sides: the direct method's whole-image time over the image's object
pixels, the fit's time over the random subset of object pixels it fits (its
cost per pixel is independent of the others). Each is timed after a warm
run. Prints a line per run, then one JSON line. Targets: direct >= 1000x
faster per object pixel; its m error within 1.5x of the fit's for m in
[0.1, 0.5]; below the lighting resolution (m <= 0.05) the numbers say which
is better.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from lightstage.messages.brdf import ior_from_f0, specular_cos
from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.camera.sim.render import render_emissions
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut

M_BINS = [(0.0, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, 0.35), (0.35, 0.5), (0.5, 1.0)]


def frame_about(v: np.ndarray):
    """Orthonormal (a, b) perpendicular to each view vector v (P, 3)."""
    ref = np.where(np.abs(v[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(ref, v)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, np.cross(v, a)


def normal_from(params, v, a, b):
    """Normal from (tilt t, azimuth p) about the view vector."""
    t, p = params[:, 1], params[:, 2]
    return (np.cos(t)[:, None] * v + np.sin(t)[:, None] * (np.cos(p)[:, None] * a + np.sin(p)[:, None] * b))


def model(params, v, a, b, dirs, weights):
    """Specular OLAT values (P, n_leds) for per-pixel (rho_s, tilt, azimuth, log m)."""
    n = normal_from(params, v, a, b)
    m = np.exp(params[:, 3])
    # the Fresnel curve follows rho_s, as the simulator's does (messages.brdf.ior_from_f0)
    R = specular_cos(dirs[None], v[:, None], n[:, None], m[:, None], ior=ior_from_f0(params[:, 0])[:, None])
    return params[:, :1] * R * weights[None]


def initial_guess(S, v, a, b, dirs, weights):
    k = np.argmax(S / weights[None], axis=1)
    h = dirs[k] + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    t = np.arccos(np.clip(np.sum(h * v, 1), -1, 1))
    p = np.arctan2(np.sum(h * b, 1), np.sum(h * a, 1))
    x = np.stack([np.ones(len(S)), t, p, np.full(len(S), np.log(0.2))], 1)
    peak = model(x, v, a, b, dirs, weights).max(1)
    x[:, 0] = np.clip(S.max(1) / np.maximum(peak, 1e-12), 1e-4, 5.0)
    return x


LOWER = np.array([0.0, 0.0, -np.inf, np.log(0.005)])  # rho_s, tilt, azimuth, log m
UPPER = np.array([10.0, np.pi / 2, np.inf, np.log(1.5)])
F0_RANGE = (1e-4, 0.998)  # where ior_from_f0 follows rho_s (it clips outside)


def _fresnel_and_slope(c, eta):
    """Dielectric Fresnel F(c, eta) (as :func:`messages.brdf.fresnel_dielectric`) and dF/d eta.

    g = sqrt(eta^2 - 1 + c^2), a = (g - c) / (g + c), b = (c (g + c) - 1) / (c (g - c) + 1),
    F = a^2 (1 + b^2) / 2; da/dg = 2c / (g + c)^2, db/dg = 2c (1 - c^2) / (c (g - c) + 1)^2, dg/d eta = eta / g.
    """
    c = np.clip(c, 0.0, 1.0)
    g = np.sqrt(np.maximum(eta * eta - 1.0 + c * c, 1e-30))
    a = (g - c) / (g + c)
    den = c * (g - c) + 1.0
    b = (c * (g + c) - 1.0) / den
    F = 0.5 * a * a * (1.0 + b * b)
    dF_dg = a * (2 * c / (g + c) ** 2) * (1.0 + b * b) + a * a * b * (2 * c * (1 - c * c) / den ** 2)
    return F, dF_dg * eta / g


class OlatGeometry:
    """What does not change while a pixel is fitted: its view frame and the half vectors of its LEDs."""

    def __init__(self, v, dirs, weights):
        self.v = np.asarray(v, np.float64)
        self.a, self.b = frame_about(self.v)
        self.dirs = np.asarray(dirs, np.float64)
        self.weights = np.asarray(weights, np.float64)
        h = self.dirs[None] + self.v[:, None]
        self.h = h / np.linalg.norm(h, axis=-1, keepdims=True)  # (P, N, 3)
        self.vh = np.einsum("pnc,pc->pn", self.h, self.v)

    def take(self, sel) -> "OlatGeometry":
        out = object.__new__(OlatGeometry)
        out.v, out.a, out.b, out.h, out.vh = self.v[sel], self.a[sel], self.b[sel], self.h[sel], self.vh[sel]
        out.dirs, out.weights = self.dirs, self.weights
        return out


def model_and_jacobian(x, geo: OlatGeometry):
    """Specular OLAT values y (P, N) of :func:`model` and their analytic derivatives dy/dx (P, N, 4).

    y = w rho F(v.h) / F(1) D(n.h) G / (4 n.v), x = (rho_s, tilt t, azimuth p, s = log m):

    * dy/ds = y (2 tan^2(t_h) / m^2 - 2)  (Beckmann: ln D = -tan^2 / m^2 - ln(pi m^2 cos^4))
    * dy/drho = y(rho = 1) + y d ln(F(v.h) / F(1)) / d eta * d eta / d rho, eta = (1 + r) / (1 - r), r = sqrt
      rho, d eta / d rho = 1 / (r (1 - r)^2) (0 where ior_from_f0 clips)
    * dy/dn = y (d ln D / d(n.h) h + d ln G / dn - v / (n.v)), d ln D / d(n.h) = 2 / (m^2 c^3) - 4 / c;
      ln G: 0 where G = 1, h / (n.h) + v / (n.v) or h / (n.h) + l / (n.l) on the V-cavity's active side;
      then the chain rule through n = cos t v + sin t (cos p a + sin p b).
    """
    rho, t, p, s = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    m2 = np.exp(2 * s)[:, None]
    ct, st, cp, sp = np.cos(t), np.sin(t), np.cos(p), np.sin(p)
    e = cp[:, None] * geo.a + sp[:, None] * geo.b
    n = ct[:, None] * geo.v + st[:, None] * e
    dn_dt = -st[:, None] * geo.v + ct[:, None] * e
    dn_dp = st[:, None] * (-sp[:, None] * geo.a + cp[:, None] * geo.b)
    nl = n @ geo.dirs.T
    nh = np.einsum("pc,pnc->pn", n, geo.h)
    nv = np.maximum(ct, 1e-6)[:, None]  # n.v = cos t: v is the frame's axis
    c = np.clip(nh, 1e-6, 1.0)
    tan2 = (1.0 - c * c) / (c * c)
    D = np.exp(-tan2 / m2) / (np.pi * m2 * c ** 4)
    vh = np.maximum(geo.vh, 1e-12)
    g_view, g_light = 2 * nh * nv / vh, 2 * nh * nl / vh
    G = np.clip(np.minimum(g_view, g_light), 0.0, 1.0)
    f0 = np.clip(rho, *F0_RANGE)
    r = np.sqrt(f0)
    eta = ((1 + r) / (1 - r))[:, None]
    F, dF = _fresnel_and_slope(geo.vh, eta)
    F1, dF1 = _fresnel_and_slope(np.ones(1), eta)
    lit = (nl > 0) & (nv > 1e-6) & (nh > 0)
    unit = np.where(lit, geo.weights[None] * (F / F1) * D * G / (4 * nv), 0.0)  # y at rho_s = 1
    y = rho[:, None] * unit
    J = np.empty(y.shape + (4,))
    deta = np.where((rho > F0_RANGE[0]) & (rho < F0_RANGE[1]), 1.0 / (r * (1 - r) ** 2), 0.0)[:, None]
    J[..., 0] = unit + y * (dF / np.maximum(F, 1e-300) - dF1 / F1) * deta
    J[..., 3] = y * (2 * tan2 / m2 - 2)
    # d ln y / d(n . u) for u = h, v, l: the coefficients of the gradient in n
    k_h = np.where(nh > 1e-6, 2 / (m2 * c ** 3) - 4 / c, 0.0)
    active = np.minimum(g_view, g_light) < 1.0
    view_side = active & (g_view <= g_light)
    light_side = active & ~view_side
    k_h = k_h + np.where(active, 1 / np.maximum(nh, 1e-12), 0.0)
    k_v = np.where(view_side, 0.0, -1 / nv)  # the V-cavity's v / (n.v) cancels 1 / (4 n.v)'s
    k_l = np.where(light_side, 1 / np.maximum(nl, 1e-12), 0.0)
    for j, dn in ((1, dn_dt), (2, dn_dp)):
        h_dn = np.einsum("pnc,pc->pn", geo.h, dn)
        J[..., j] = y * (k_h * h_dn + k_v * np.sum(geo.v * dn, -1)[:, None] + k_l * (dn @ geo.dirs.T))
    return y, J


def fit_pixels(S, v, dirs, weights, *, batch: int = 2048, noise_sd=None, iterations: int = 40):
    """Fit (rho_s, normal, m) per pixel: batched Levenberg-Marquardt with the analytic Jacobian.

    Vectorised over pixels: each iteration evaluates the model and its Jacobian for every pixel still
    improving, solves the damped 4 x 4 normal equations (J^T J + lambda diag(J^T J)) dx = -J^T r of all of
    them at once, keeps a step where it lowers that pixel's cost (lambda / 3) and refuses it otherwise
    (lambda x 4); parameters are projected onto their bounds. A pixel stops when a kept step changed its
    cost by less than 1e-10 of it, moved no parameter by more than 1e-9 (relative), or fits exactly. Residuals are relative to each pixel's peak. A pixel counts as failed
    when rho_s or m ends at a bound or its residual stays above what its noise explains (3x the noise
    RMS, at least 1e-3 of its peak). Returns params, normals, and stats.
    """
    S = np.asarray(S, np.float64)
    P, N = S.shape
    geo_all = OlatGeometry(v, dirs, weights)
    x_all = initial_guess(S, geo_all.v, geo_all.a, geo_all.b, geo_all.dirs, geo_all.weights)
    fails = np.zeros(P, bool)
    evaluations = 0
    done_after = []
    for start in range(0, P, batch):
        sl = slice(start, min(P, start + batch))
        geo = geo_all.take(sl)
        scale = np.maximum(S[sl].max(1, keepdims=True), 1e-12)
        target = S[sl] / scale
        x = x_all[sl].copy()
        y, J = model_and_jacobian(x, geo)
        evaluations += 1
        res = y / scale - target
        J /= scale[..., None]
        cost = np.sum(res * res, 1)
        lam = np.full(len(x), 1e-3)
        active = np.arange(len(x))
        used = 0
        for _ in range(iterations):
            if active.size == 0:
                break
            used += 1
            Ja, ra = J[active], res[active]
            A = np.einsum("pni,pnj->pij", Ja, Ja)
            g = np.einsum("pni,pn->pi", Ja, ra)
            diag = np.einsum("pii->pi", A)
            damped = A + (lam[active, None] * diag + 1e-12)[..., None] * np.eye(4)
            step = np.linalg.solve(damped, -g[..., None])[..., 0]
            trial = np.clip(x[active] + step, LOWER, UPPER)
            yt, Jt = model_and_jacobian(trial, geo.take(active))
            evaluations += 1
            rt = yt / scale[active] - target[active]
            ct = np.sum(rt * rt, 1)
            better = ct < cost[active]
            keep = active[better]
            tiny_step = np.max(np.abs(trial - x[active]) / (1.0 + np.abs(x[active])), 1) < 1e-9
            converged = better & ((cost[active] - ct <= 1e-10 * cost[active]) | tiny_step | (ct < 1e-24))
            x[keep], res[keep], cost[keep] = trial[better], rt[better], ct[better]
            J[keep] = Jt[better] / scale[keep][..., None]
            lam[keep] /= 3.0
            lam[active[~better]] = np.minimum(lam[active[~better]] * 4.0, 1e12)
            stalled = ~better & (lam[active] >= 1e12)
            active = active[~(converged | stalled)]
        done_after.append(used)
        x_all[sl] = x
        at_bound = np.any(np.isclose(x[:, [0, 3]], LOWER[[0, 3]]) | np.isclose(x[:, [0, 3]], UPPER[[0, 3]]), 1)
        rms = np.sqrt(cost / N)
        allowed = np.maximum(3 * (noise_sd[sl] if noise_sd is not None else 0.0) / scale[:, 0], 1e-3)
        fails[sl] = at_bound | (rms > allowed)
    normals = normal_from(x_all, geo_all.v, geo_all.a, geo_all.b)
    return x_all, normals, {"solver": "batched Levenberg-Marquardt, analytic Jacobian",
                            "iterations_max": iterations, "iterations_used": max(done_after),
                            "function_evaluations": int(evaluations), "batches": len(done_after),
                            "batch_pixels": batch, "failures": int(fails.sum()),
                            "failure_fraction": round(float(fails.mean()), 4)}


def fit_pixels_scipy(S, v, dirs, weights, *, batch: int = 250, noise_sd=None):
    """The first baseline: scipy's ``least_squares`` (trust region reflective, finite differences over a
    block-sparse Jacobian). Kept to measure against the batched LM (``--compare-scipy``).

    A pixel counts as failed when a parameter ends at a bound or its residual
    stays above what its noise explains (3x the noise RMS, at least 1e-3 of its peak).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import block_diag, csr_matrix

    P, N = S.shape
    a, b = frame_about(v)
    x0 = initial_guess(S, v, a, b, dirs, weights)
    out = x0.copy()
    nfev, fails = 0, np.zeros(P, bool)
    lo = np.array([0.0, 0.0, -4 * np.pi, np.log(0.005)])
    hi = np.array([10.0, np.pi / 2, 4 * np.pi, np.log(1.5)])
    for s in range(0, P, batch):
        sl = slice(s, min(P, s + batch))
        n = sl.stop - sl.start
        scale = np.maximum(S[sl].max(1, keepdims=True), 1e-12)  # each pixel's residuals relative to its peak
        vv, aa, bb = v[sl], a[sl], b[sl]
        target = S[sl] / scale

        def fun(x):
            return (model(x.reshape(n, 4), vv, aa, bb, dirs, weights) / scale - target).ravel()

        sparsity = block_diag([csr_matrix(np.ones((N, 4)))] * n, format="csr")
        res = least_squares(fun, x0[sl].ravel(), jac_sparsity=sparsity, method="trf", tr_solver="lsmr",
                            bounds=(np.tile(lo, n), np.tile(hi, n)), x_scale="jac", max_nfev=60)
        nfev += res.nfev
        x = res.x.reshape(n, 4)
        out[sl] = x
        at_bound = np.any(np.isclose(x[:, [0, 3]], lo[[0, 3]]) | np.isclose(x[:, [0, 3]], hi[[0, 3]]), 1)
        rms = np.sqrt(np.mean(res.fun.reshape(n, N) ** 2, 1))
        allowed = np.maximum(3 * (noise_sd[sl] if noise_sd is not None else 0.0) / scale[:, 0], 1e-3)
        fails[sl] = at_bound | (rms > allowed)
    normals = normal_from(out, v, a, b)
    return out, normals, {"function_evaluations": int(nfev), "batches": -(-P // batch), "batch_pixels": batch,
                          "failures": int(fails.sum()), "failure_fraction": round(float(fails.mean()), 4)}


def angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def per_bin(m_true, nerr, mrel, theta, tmax=60.0):
    rows = []
    for lo, hi in M_BINS:
        sel = (m_true > lo + 1e-9) & (m_true <= hi + 1e-9) & (theta <= tmax)
        if sel.sum():
            rows.append({"m": [lo, hi], "pixels": int(sel.sum()),
                         "normal_err_deg": round(float(np.median(nerr[sel])), 4),
                         "m_rel_err": round(float(np.nanmedian(mrel[sel])), 4)})
    return rows


def _direct(S, D, K, pose, prog, lut, runs: int = 7) -> tuple[dict, float]:
    """The direct method on a gradient session: (maps, seconds), the median of ``runs`` after a warm run (one
    estimate of a 256^2 session takes ~20 ms, so a single one is at the mercy of the machine's noise)."""
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                  K, pose)
    estimate_maps(cap, prog, lut)  # warm: tables, thread pool
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        maps = estimate_maps(cap, prog, lut).maps
        times.append(time.perf_counter() - t0)
    return maps, statistics.median(times)


def _fit(So, v, layout, sd, solver) -> tuple[dict, float]:
    fitter = fit_pixels if solver == "lm" else fit_pixels_scipy
    fitter(So[:32], v[:32], layout.directions, layout.weights, noise_sd=None if sd is None else sd[:32])  # warm
    t0 = time.perf_counter()
    params, normals, stats = fitter(So, v, layout.directions, layout.weights, noise_sd=sd)
    return {"params": params, "normals": normals, "stats": stats}, time.perf_counter() - t0


def _score(out: dict, maps, fits: dict, times: dict, *, pick, object_pixels: int, n_true, m_true, rho_true,
           theta, m_valid, low) -> dict:
    """Times per million *object* pixels on both sides, and the accuracy columns of each method."""
    direct_per_mp = times["direct"] / (object_pixels / 1e6)
    out["object_pixels"] = object_pixels
    out["direct_s_per_MP_object"] = round(direct_per_mp, 4)
    dir_nerr = angle(maps["specular_normal"].reshape(-1, 3)[pick], n_true)
    dir_mrel = np.abs(maps["beckmann_m"].ravel()[pick] / m_true - 1)
    dir_rho = np.abs(maps["specular_albedo_coeff"].ravel()[pick] / rho_true - 1)
    mid = m_valid & (m_true >= 0.1 - 1e-9) & (m_true <= 0.5 + 1e-9) & (theta <= 60)
    out["m_0.1_to_0.5"] = {"pixels": int(mid.sum()), "direct_m_rel_err": _med(dir_mrel[mid]),
                           "direct_normal_err_deg": _med(dir_nerr[mid]), "direct_rho_s_rel_err": _med(dir_rho[mid])}
    out["all_normal_err_deg"] = {"direct": _med(dir_nerr[theta <= 60])}
    for solver, fit in fits.items():
        per_mp = times[solver] / (len(pick) / 1e6)
        nerr = angle(fit["normals"], n_true)
        mrel = np.abs(np.exp(fit["params"][:, 3]) / m_true - 1)
        rho = np.abs(fit["params"][:, 0] / rho_true - 1)
        out[f"fit_{solver}"] = {"s_per_MP_object": round(per_mp, 2), "speedup": round(per_mp / direct_per_mp, 1),
                                **fit["stats"]}
        out["m_0.1_to_0.5"].update({f"fit_{solver}_m_rel_err": _med(mrel[mid]),
                                    f"fit_{solver}_normal_err_deg": _med(nerr[mid]),
                                    f"fit_{solver}_rho_s_rel_err": _med(rho[mid])})
        out["all_normal_err_deg"][f"fit_{solver}"] = _med(nerr[theta <= 60])
        if solver == "lm":
            out["bins_fit"] = per_bin(np.where(m_valid, m_true, np.nan), nerr, mrel, theta)
            if low is not None and low.any():
                b = {"pixels": int(low.sum()), "direct_m_rel_err": _med(dir_mrel[low]),
                     "fit_m_rel_err": _med(mrel[low]), "direct_normal_err_deg": _med(dir_nerr[low]),
                     "fit_normal_err_deg": _med(nerr[low]),
                     "direct_flagged_low_confidence": round(float((maps["confidence"].ravel()[pick][low] < 0.5)
                                                                  .mean()), 4)}
                b["better_m"] = "direct" if b["direct_m_rel_err"] < b["fit_m_rel_err"] else "fit"
                b["better_normal"] = "direct" if b["direct_normal_err_deg"] < b["fit_normal_err_deg"] else "fit"
                out["below_resolution"] = b
    out["bins_direct"] = per_bin(np.where(m_valid, m_true, np.nan), dir_nerr, dir_mrel, theta)
    r = out["m_0.1_to_0.5"]
    out["speedup"] = out["fit_lm"]["speedup"]
    out["m_error_ratio_direct_over_fit"] = round(r["direct_m_rel_err"] / max(r["fit_lm_m_rel_err"], 1e-9), 3) \
        if r["direct_m_rel_err"] is not None and r["fit_lm_m_rel_err"] is not None else None
    if "fit_scipy" in out:
        out["scipy_over_lm_time"] = round(times["scipy"] / times["lm"], 2)
    return out


def _noisy(S, sd, repeats, rng):
    return (S + sd / np.sqrt(repeats) * rng.standard_normal(S.shape)).astype(np.float32)


def run_scene(name: str, size: int, n_pixels: int, noise: float, seed: int = 0, equal_budget: bool = False,
              solvers=("lm",)) -> dict:
    """One simulated scene and noise level. ``equal_budget``: the gradient session spends as many
    photographs as the OLAT one (each pattern averaged 312 / 14 times), so its noise is that much lower."""
    layout = even_layout()
    prog = compile_program(layout, SETS["isotropic"], 16)
    lut = get_lut(prog, layout)
    scene = make_scene(name, SimCamera(size, size))
    rng = np.random.default_rng(seed)
    theta = np.degrees(scene.view_angle())
    # isotropic pixels, not grazing: where both methods are meant to work
    cand = np.flatnonzero((scene.mask & ~scene.anisotropic & (theta <= 70)).ravel())
    pick = np.sort(rng.choice(cand, min(n_pixels, len(cand)), replace=False))

    D, S = render_patterns(scene, layout, prog)
    sd_full = noise * np.abs(S[prog.index("full")])  # the pixel's noise floor, the same in every photograph
    repeats = (2 * layout.n) / (2 * len(prog.patterns)) if equal_budget else 1.0
    if noise:
        S = _noisy(S, sd_full[None], repeats, rng)
    maps, t_direct = _direct(S, D, scene.camera.K, scene.camera.pose, prog, lut)

    # fit: the OLAT session of the picked pixels (specular = parallel - cross per LED)
    sub = make_scene(name, SimCamera(size, size))
    keep = np.zeros(sub.mask.size, bool)
    keep[pick] = True
    sub.mask = keep.reshape(sub.mask.shape)
    _, So = render_emissions(sub, layout, np.diag(layout.weights))
    So = So.reshape(layout.n, -1)[:, pick].T.astype(np.float64)  # (P, leds)
    sd = sd_full.ravel()[pick]
    if noise:
        So = So + sd[:, None] * rng.standard_normal(So.shape)
    v = scene.view.reshape(-1, 3)[pick]
    fits, times = {}, {"direct": t_direct}
    for solver in solvers:
        fits[solver], times[solver] = _fit(So, v, layout, sd if noise else None, solver)
    m_true = scene.m1.ravel()[pick]
    out = {"renderer": "simulator", "scene": name, "noise": noise, "equal_budget": equal_budget, "size": size,
           "fit_pixels": int(len(pick)), "photographs": {"direct": round(2 * len(prog.patterns) * repeats),
                                                         "fit": 2 * layout.n}}
    return _score(out, maps, fits, times, pick=pick, object_pixels=int(scene.mask.sum()),
                  n_true=scene.normal.reshape(-1, 3)[pick], m_true=m_true,
                  rho_true=scene.specular_albedo.ravel()[pick], theta=theta.ravel()[pick],
                  m_valid=np.ones(len(pick), bool), low=m_true <= 0.05 + 1e-9)


def run_independent(n_pixels: int, noise: float, seed: int = 0, solvers=("lm",)) -> dict:
    """The independent renderer's patches (``tools.validation.renderer``: slope-space lobes, height-correlated
    Smith or V-cavity, exact or Schlick Fresnel, dielectrics and conductors, Beckmann and GGX, LED discs):
    neither method's model is the renderer's. m errors on the Beckmann patches (the fit's and the maps' m
    mean Beckmann m; a GGX patch has an alpha), normal errors on all; rho_s against F(1) of each material."""
    from dataclasses import replace

    from lightstage.tools.validation.renderer import FAMILY, patch_scene, render

    layout = even_layout()
    prog = compile_program(layout, SETS["isotropic"], 16)
    lut = get_lut(prog, layout)
    scene = patch_scene(FAMILY, roughness=(0.1, 0.2, 0.3, 0.5), views=((0, 30), (30, 60)), pixels=64, seed=seed)
    rng = np.random.default_rng(seed)
    S, D = render(scene, layout.directions, prog.emission, seed=seed)
    S, D = S.astype(np.float32), D.astype(np.float32)
    sd_full = noise * np.abs(S[prog.index("full")])
    if noise:
        S = _noisy(S, sd_full[None], 1.0, rng)
    maps, t_direct = _direct(S, D, scene.K, scene.pose, prog, lut)
    h, w = scene.shape
    pick = np.sort(rng.choice(h * w, min(n_pixels, h * w), replace=False))

    def row(a):
        a = np.asarray(a)
        return a.reshape(h * w, *a.shape[2:])[pick][None]

    sub = replace(scene, view=row(scene.view), normal=row(scene.normal), tangent=row(scene.tangent),
                  rough_t=row(scene.rough_t), rough_b=row(scene.rough_b), material=row(scene.material),
                  theta_deg=row(scene.theta_deg), view_bin=row(scene.view_bin))
    So, _ = render(sub, layout.directions, np.diag(layout.weights), seed=seed)
    So = So.reshape(layout.n, -1).T.astype(np.float64)
    sd = sd_full.ravel()[pick]
    if noise:
        So = So + sd[:, None] * rng.standard_normal(So.shape)
    fits, times = {}, {"direct": t_direct}
    for solver in solvers:
        fits[solver], times[solver] = _fit(So, scene.view.reshape(-1, 3)[pick], layout, sd if noise else None,
                                           solver)
    beckmann = np.array([m.distribution == "beckmann" for m in FAMILY])[scene.material.ravel()[pick]]
    out = {"renderer": "independent", "scene": "patches (8 materials x m 0.1-0.5 x view 0-60)", "noise": noise,
           "equal_budget": False, "size": f"{w}x{h}", "fit_pixels": int(len(pick)),
           "photographs": {"direct": 2 * len(prog.patterns), "fit": 2 * layout.n}}
    return _score(out, maps, fits, times, pick=pick, object_pixels=h * w, n_true=scene.normal.reshape(-1, 3)[pick],
                  m_true=scene.rough.ravel()[pick], rho_true=scene.f0.ravel()[pick],
                  theta=scene.theta_deg.ravel()[pick], m_valid=beckmann, low=None)


def _med(x):
    x = x[np.isfinite(x)]
    return round(float(np.median(x)), 4) if x.size else None


def _line(r) -> str:
    mm = r["m_0.1_to_0.5"]
    label = f"{r['renderer']:11s} {r['scene'][:7]:7s} noise {r['noise']:.2f}{' (equal budget)' if r['equal_budget'] else ''}"
    text = (f"{label}: direct {r['direct_s_per_MP_object']:.3f} s/MP, LM fit {r['fit_lm']['s_per_MP_object']:.0f} "
            f"s/MP (x{r['speedup']:.0f}); m err (0.1-0.5) direct {mm['direct_m_rel_err']} fit "
            f"{mm['fit_lm_m_rel_err']}; normal err direct {mm['direct_normal_err_deg']} fit "
            f"{mm['fit_lm_normal_err_deg']}; fit failures {r['fit_lm']['failures']}/{r['fit_pixels']}")
    if "fit_scipy" in r:
        text += (f"; scipy {r['fit_scipy']['s_per_MP_object']:.0f} s/MP ({r['scipy_over_lm_time']}x the LM's time, "
                 f"m err {mm['fit_scipy_m_rel_err']}, normal {mm['fit_scipy_normal_err_deg']})")
    if "below_resolution" in r:
        b = r["below_resolution"]
        text += (f"\n        m <= 0.05: m err direct {b['direct_m_rel_err']} fit {b['fit_m_rel_err']}, normal "
                 f"direct {b['direct_normal_err_deg']} fit {b['fit_normal_err_deg']} deg; direct flags "
                 f"{100 * b['direct_flagged_low_confidence']:.0f} % low confidence")
    return text


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pixels", type=int, default=1500, help="pixels fitted per scene")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--scenes", default="chart,orange")
    ap.add_argument("--compare-scipy", action="store_true",
                    help="also fit with scipy's least_squares (the first baseline) on the same pixels")
    ap.add_argument("--no-independent", action="store_true", help="skip the independent renderer's patches")
    args = ap.parse_args(argv)
    solvers = ("lm", "scipy") if args.compare_scipy else ("lm",)
    runs = []
    for name in args.scenes.split(","):
        for noise, equal in ((0.0, False), (0.01, False), (0.01, True)):
            runs.append(run_scene(name, args.size, args.pixels, noise, equal_budget=equal, solvers=solvers))
            print(_line(runs[-1]), file=sys.stderr)
    if not args.no_independent:
        for noise in (0.0, 0.01):
            runs.append(run_independent(args.pixels, noise, solvers=solvers))
            print(_line(runs[-1]), file=sys.stderr)
    speed_ok = all(r["speedup"] >= 1000 for r in runs)
    ratios = {f"{r['renderer']}/{r['scene'].split()[0]}/noise{r['noise']}{'/equal_budget' if r['equal_budget'] else ''}":
              r["m_error_ratio_direct_over_fit"] for r in runs}
    ratio_ok = {k: (v is not None and v <= 1.5) for k, v in ratios.items()}
    print(json.dumps({"benchmark": "fit_baseline", "runs": runs, "speedup_min": min(r["speedup"] for r in runs),
                      "m_error_ratio_direct_over_fit": ratios,
                      "targets": {"speedup >= 1000 (per object pixel)": speed_ok,
                                  "m error within 1.5x of the fit (m 0.1-0.5)": ratio_ok},
                      "meets_target": speed_ok and all(ratio_ok.values())}))


if __name__ == "__main__":
    main()
