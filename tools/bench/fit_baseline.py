"""Baseline: per-pixel measure-and-fit on OLAT photographs against direct gradient estimation.

    python -m tools.bench.fit_baseline [--pixels 1500] [--size 256] [--scenes chart,orange]

The seed's claim is that second-order gradients give roughness directly, with
no per-pixel optimisation. The approach a user would otherwise pick:
photograph the subject one light at a time (OLAT, both polarizations: two
photographs per LED, 312 for 156 LEDs), separate the specular, and fit the
same Torrance-Sparrow/Beckmann model per pixel.

The fit: unknowns rho_s, the normal (two angles about the view vector) and
log m per pixel; residuals the 156 specular OLAT values; scipy's
``least_squares`` (trust region reflective) on a batch of pixels at once with
a block-diagonal Jacobian sparsity (``jac_sparsity``), so the finite
differences perturb every pixel's parameter k in one evaluation: vectorised
across pixels as far as scipy allows. Start: the brightest LED's half vector
as normal, m = 0.2, rho_s matched to the peak. Iterations (function
evaluations) and failures (no convergence, or parameters stuck at a bound)
are recorded.

Both methods run on the same simulated scene, with and without 1 % image
noise: Gaussian, of the same absolute std in every photograph of a pixel,
1 % of that pixel's specular signal under the full pattern -- a camera with
a fixed noise floor, so a photograph lit by one LED is much noisier,
relatively, than one lit by a gradient over all of them. The fit
runs on a random subset of object pixels (its cost per pixel is independent
of the others, so time per megapixel is that of the subset scaled); the
direct method estimates the whole image. Prints a table, then one JSON line.
Targets: direct >= 1000x faster per megapixel; its m error within 1.5x of the
fit's for m in [0.1, 0.5]; below the lighting resolution (m <= 0.05) the
numbers say which is better.
"""

from __future__ import annotations

import argparse
import json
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


def fit_pixels(S, v, dirs, weights, *, batch: int = 250, noise_sd=None):
    """Fit (rho_s, normal, m) per pixel. Returns params, normals, and stats.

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


def run_scene(name: str, size: int, n_pixels: int, noise: float, seed: int = 0, equal_budget: bool = False) -> dict:
    """One scene and noise level. ``equal_budget``: the gradient session spends as many photographs as
    the OLAT one (each pattern averaged 312 / 14 times), so its noise is that much lower."""
    layout = even_layout()
    prog = compile_program(layout, SETS["isotropic"], 16)
    lut = get_lut(prog, layout)
    scene = make_scene(name, SimCamera(size, size))
    rng = np.random.default_rng(seed)
    theta = np.degrees(scene.view_angle())
    # isotropic pixels, not grazing: where both methods are meant to work
    cand = np.flatnonzero((scene.mask & ~scene.anisotropic & (theta <= 70)).ravel())
    pick = np.sort(rng.choice(cand, min(n_pixels, len(cand)), replace=False))

    # direct: the gradient session, all pixels
    D, S = render_patterns(scene, layout, prog)
    sd_full = noise * np.abs(S[prog.index("full")])  # the pixel's noise floor, the same in every photograph
    repeats = (2 * layout.n) / (2 * len(prog.patterns)) if equal_budget else 1.0
    if noise:
        S = S + (sd_full[None] / np.sqrt(repeats) * rng.standard_normal(S.shape)).astype(np.float32)
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                  scene.camera.K, scene.camera.pose)
    estimate_maps(cap, prog, lut)  # warm
    t0 = time.perf_counter()
    maps = estimate_maps(cap, prog, lut).maps
    t_direct = time.perf_counter() - t0

    # fit: the OLAT session of the picked pixels (specular = parallel - cross per LED)
    sub = make_scene(name, SimCamera(size, size))
    keep = np.zeros(sub.mask.size, bool)
    keep[pick] = True
    sub.mask = keep.reshape(sub.mask.shape)
    olat = np.diag(layout.weights)
    _, So = render_emissions(sub, layout, olat)
    So = So.reshape(layout.n, -1)[:, pick].T  # (P, leds)
    sd = sd_full.ravel()[pick]
    if noise:
        So = So + sd[:, None] * rng.standard_normal(So.shape)
    v = scene.view.reshape(-1, 3)[pick]
    t0 = time.perf_counter()
    params, normals, fit_stats = fit_pixels(So, v, layout.directions, layout.weights, noise_sd=sd)
    t_fit = time.perf_counter() - t0

    n_true = scene.normal.reshape(-1, 3)[pick]
    m_true = scene.m1.ravel()[pick]
    th = theta.ravel()[pick]
    fit_nerr = angle(normals, n_true)
    fit_mrel = np.abs(np.exp(params[:, 3]) / m_true - 1)
    dir_nerr = angle(maps["specular_normal"].reshape(-1, 3)[pick], n_true)
    dir_mrel = np.abs(maps["beckmann_m"].ravel()[pick] / m_true - 1)
    mid = (m_true >= 0.1 - 1e-9) & (m_true <= 0.5 + 1e-9) & (th <= 60)
    low = m_true <= 0.05 + 1e-9
    direct_per_mp = t_direct / (size * size / 1e6)
    fit_per_mp = t_fit / (len(pick) / 1e6)
    out = {"scene": name, "noise": noise, "equal_budget": equal_budget, "size": size, "fit_pixels": int(len(pick)),
           "photographs": {"direct": round(2 * len(prog.patterns) * repeats), "fit": 2 * layout.n},
           "direct_s_per_MP": round(direct_per_mp, 4), "fit_s_per_MP": round(fit_per_mp, 1),
           "speedup": round(fit_per_mp / direct_per_mp, 1), "fit": fit_stats,
           "m_0.1_to_0.5": {"direct_m_rel_err": _med(dir_mrel[mid]), "fit_m_rel_err": _med(fit_mrel[mid]),
                            "direct_normal_err_deg": _med(dir_nerr[mid]), "fit_normal_err_deg": _med(fit_nerr[mid])},
           "bins_direct": per_bin(m_true, dir_nerr, dir_mrel, th), "bins_fit": per_bin(m_true, fit_nerr, fit_mrel, th)}
    r = out["m_0.1_to_0.5"]
    out["m_error_ratio_direct_over_fit"] = round(r["direct_m_rel_err"] / max(r["fit_m_rel_err"], 1e-9), 3) \
        if r["direct_m_rel_err"] is not None and r["fit_m_rel_err"] is not None else None
    if low.any():
        out["below_resolution"] = {"pixels": int(low.sum()), "direct_m_rel_err": _med(dir_mrel[low]),
                                   "fit_m_rel_err": _med(fit_mrel[low]), "direct_normal_err_deg": _med(dir_nerr[low]),
                                   "fit_normal_err_deg": _med(fit_nerr[low]),
                                   "direct_flagged_low_confidence": round(float(
                                       (maps["confidence"].ravel()[pick][low] < 0.5).mean()), 4)}
        b = out["below_resolution"]
        out["below_resolution"]["better_m"] = "direct" if b["direct_m_rel_err"] < b["fit_m_rel_err"] else "fit"
        out["below_resolution"]["better_normal"] = "direct" if b["direct_normal_err_deg"] < \
            b["fit_normal_err_deg"] else "fit"
    return out


def _med(x):
    x = x[np.isfinite(x)]
    return round(float(np.median(x)), 4) if x.size else None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pixels", type=int, default=1500, help="pixels fitted per scene")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--scenes", default="chart,orange")
    args = ap.parse_args(argv)
    runs = []
    for name in args.scenes.split(","):
        for noise, equal in ((0.0, False), (0.01, False), (0.01, True)):
            r = run_scene(name, args.size, args.pixels, noise, equal_budget=equal)
            runs.append(r)
            mm = r["m_0.1_to_0.5"]
            print(f"{name:7s} noise {noise:.2f}{' (equal photo budget)' if equal else ''}: direct {r['direct_s_per_MP']:.3f} s/MP, fit {r['fit_s_per_MP']:.0f} "
                  f"s/MP (x{r['speedup']:.0f}); m err (0.1-0.5) direct {mm['direct_m_rel_err']} fit "
                  f"{mm['fit_m_rel_err']}; normal err direct {mm['direct_normal_err_deg']} fit "
                  f"{mm['fit_normal_err_deg']}; fit failures {r['fit']['failures']}/{r['fit_pixels']}",
                  file=sys.stderr)
            if "below_resolution" in r:
                b = r["below_resolution"]
                print(f"        m <= 0.05: m err direct {b['direct_m_rel_err']} fit {b['fit_m_rel_err']}, normal "
                      f"direct {b['direct_normal_err_deg']} fit {b['fit_normal_err_deg']} deg; direct flags "
                      f"{100 * b['direct_flagged_low_confidence']:.0f} % low confidence", file=sys.stderr)
    speed_ok = all(r["speedup"] >= 1000 for r in runs)
    ratios = {f"{r['scene']}/noise{r['noise']}{'/equal_budget' if r['equal_budget'] else ''}":
              r["m_error_ratio_direct_over_fit"] for r in runs}
    ratio_ok = {k: (v is not None and v <= 1.5) for k, v in ratios.items()}
    print(json.dumps({"benchmark": "fit_baseline", "runs": runs, "speedup_min": min(r["speedup"] for r in runs),
                      "m_error_ratio_direct_over_fit": ratios,
                      "targets": {"speedup >= 1000": speed_ok, "m error within 1.5x of the fit (m 0.1-0.5)": ratio_ok},
                      "meets_target": speed_ok and all(ratio_ok.values())}))


if __name__ == "__main__":
    main()
