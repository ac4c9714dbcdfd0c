"""Accuracy benchmark: the reflectance core measured on two renderers, per model, m bin and view bin.

    python -m tools.bench.accuracy [--size 512] [--layout even] [--independent-layouts even,even:350]
                                   [--pixels 256] [--skip-own | --skip-independent]

1. Own simulator (``nodes.camera.sim``, the model the tables are built on):
   the ``chart`` scene (and a Lambertian ``sphere`` for the diffuse normal),
   noise-free and at 1 % sensor noise (as below, each sphere exposed on its own).
2. Independent renderer (``tools.validation``: its own code, slope-space
   microfacets, height-correlated Smith, Schlick and complex Fresnel,
   conductors, GGX, Monte-Carlo over finite LED discs), on each layout given,
   noise-free and at 1 % sensor noise (shot + read + 12-bit quantisation of
   the raw parallel and cross photographs, see ``renderer.expose``).

Prints the tables on stderr, then one JSON line with every target, its
measured value and pass/fail, and every row of both tables.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from lightstage.messages.layouts import layout_from_spec
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut
from lightstage.tools.validation.measure import angle_deg
from lightstage.tools.validation.renderer import Sensor, expose

M_BINS = [(0.03, 0.05), (0.075, 0.1), (0.125, 0.15), (0.2, 0.25), (0.3, 0.35), (0.4, 0.5), (0.6, 0.6)]
THETA_BINS = [(0, 30), (30, 45), (45, 60), (60, 75)]


def run(layout, set_name: str, size: int, *, scene="chart", noise=0.0, seed=0, **scene_kw):
    prog = compile_program(layout, SETS[set_name], 16)
    lut = get_lut(prog, layout)
    sc = make_scene(scene, SimCamera(size, size), **scene_kw)
    D, S = render_patterns(sc, layout, prog)
    model = scale = saturated = None
    if noise:  # sensor noise on the raw photographs, each object exposed on its own median (renderer.expose)
        S, Dm, model, scale, saturated = expose(S, D.mean(-1), Sensor(noise=noise), full_index=prog.index("full"),
                                                groups=sc.segment, seed=seed)
        D = D * (Dm / np.maximum(D.mean(-1), 1e-30))[..., None]  # the colour channels share the mono noise
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                  sc.camera.K, sc.camera.pose, noise=model, scale_map=scale, saturated=saturated)
    return sc, estimate_maps(cap, prog, lut).maps


def binned(sc, maps, theta):
    rows = []
    iso = sc.mask & ~sc.anisotropic
    nerr = angle_deg(maps["specular_normal"], sc.normal)
    mrel = np.abs(maps["beckmann_m"] / sc.m1 - 1)
    arel = np.abs(maps["specular_albedo_coeff"] / sc.specular_albedo - 1)
    for lo, hi in M_BINS:
        for tlo, thi in THETA_BINS:
            sel = iso & (sc.m1 >= lo - 1e-9) & (sc.m1 <= hi + 1e-9) & (theta >= tlo) & (theta < thi)
            if not sel.any():
                continue
            rows.append({"m": [lo, hi], "theta_deg": [tlo, thi], "pixels": int(sel.sum()),
                         "normal_err_deg": round(float(np.median(nerr[sel])), 3),
                         "m_rel_err": round(float(np.nanmedian(mrel[sel])), 4),
                         "albedo_rel_err": round(float(np.nanmedian(arel[sel])), 4),
                         "valid_fraction": round(float(maps["valid"][sel].mean()), 3)})
    return rows


def own_simulator(layout, size: int) -> tuple[list, list, list]:
    """The own simulator's targets and bins (noise-free, 1 % noise)."""
    sc, maps = run(layout, "isotropic", size)
    theta = np.degrees(sc.view_angle())
    iso = sc.mask & ~sc.anisotropic

    def sel(lo, hi, tmax):
        return iso & (sc.m1 >= lo - 1e-9) & (sc.m1 <= hi + 1e-9) & (theta <= tmax)

    targets = []

    def target(name, condition, value, limit, cmp="<="):
        ok = value <= limit if cmp == "<=" else value >= limit
        targets.append({"quantity": name, "condition": condition, "measured": round(float(value), 4),
                        "target": f"{cmp} {limit}", "pass": bool(ok)})

    s = sel(0.1, 0.3, 45)
    target("specular normal median error (deg)", "m in [0.1, 0.3], view <= 45 deg",
           np.median(angle_deg(maps["specular_normal"][s], sc.normal[s])), 0.5)
    s = sel(0.1, 0.5, 60)
    target("Beckmann m median relative error", "m in [0.1, 0.5], view <= 60 deg",
           np.nanmedian(np.abs(maps["beckmann_m"][s] / sc.m1[s] - 1)), 0.05)
    s = sel(0.1, 0.5, 75)
    target("specular albedo coefficient median relative error", "m in [0.1, 0.5], view <= 75 deg",
           np.nanmedian(np.abs(maps["specular_albedo_coeff"][s] / sc.specular_albedo[s] - 1)), 0.03)
    low = iso & (sc.m1 <= 0.05)
    target("fraction flagged low confidence", "m <= 0.05", np.mean(maps["confidence"][low] < 0.5), 0.95, ">=")
    table = binned(sc, maps, theta)

    scn, mapsn = run(layout, "isotropic", size, noise=0.01, seed=11)
    thn = np.degrees(scn.view_angle())
    s = scn.mask & ~scn.anisotropic & (scn.m1 >= 0.2) & (thn <= 75)
    target("Beckmann m median relative error, 1 % sensor noise", "m >= 0.2, view <= 75 deg",
           np.nanmedian(np.abs(mapsn["beckmann_m"][s] / scn.m1[s] - 1)), 0.10)
    noise_table = binned(scn, mapsn, thn)

    scd, mapsd = run(layout, "isotropic", 256, scene="sphere", rho_s=0.0)
    s = scd.mask & (np.degrees(scd.view_angle()) <= 85)
    target("diffuse normal median error (deg)", "Lambertian, unoccluded",
           np.median(angle_deg(mapsd["diffuse_normal"][s], scd.normal[s])), 1.0)

    sca, mapsa = run(layout, "anisotropic", size)
    tha = np.degrees(sca.view_angle())
    s = sca.anisotropic & np.isclose(sca.m1, 0.1) & np.isclose(sca.m2, 0.3) & (tha <= 20)
    target("anisotropic tangent median error (deg)", "m = (0.1, 0.3), view <= 20 deg",
           np.median(angle_deg(mapsa["tangent"][s], sca.tangent[s], axis=True)), 3.0)
    target("anisotropic m1 median relative error", "m = (0.1, 0.3), view <= 20 deg",
           np.nanmedian(np.abs(mapsa["beckmann_m1"][s] / 0.1 - 1)), 0.10)
    target("anisotropic m2 median relative error", "m = (0.1, 0.3), view <= 20 deg",
           np.nanmedian(np.abs(mapsa["beckmann_m2"][s] / 0.3 - 1)), 0.10)
    low = sca.mask & ~sca.anisotropic & (sca.m1 <= 0.05)
    target("fraction flagged low confidence (anisotropic set)", "m <= 0.05",
           np.mean(mapsa["confidence"][low] < 0.5), 0.95, ">=")

    return targets, table, noise_table


#: The issue's targets on the independent renderer, view <= 30 deg, noise-free, for every model of the family.
NORMAL_TARGETS = ((0.1, 0.1), (0.2, 0.1), (0.3, 0.3), (0.5, 0.5))  # (m, median normal error <= deg)
M_TARGETS = ((0.1, 0.02), (0.2, 0.02), (0.3, 0.02), (0.5, 0.03))  # (m, median relative error <=)


def independent(layout, *, pixels: int = 256) -> tuple[list, dict]:
    """Targets and rows of the independent renderer on ``layout``: noise-free and at 1 % sensor noise."""
    from lightstage.tools.validation.measure import measure, render_once, summarise

    photos = render_once(layout, pixels=pixels)
    rows = {"noise_free": summarise(measure(layout, photos=photos))}
    noisy = measure(layout, photos=photos, noise=0.01)
    rows["sensor_1pct"] = summarise(noisy)
    targets = []

    def target(name, condition, value, limit, cmp="<="):
        ok = value <= limit if cmp == "<=" else value >= limit
        targets.append({"quantity": name, "condition": condition, "layout": layout.name, "lights": layout.n,
                        "measured": round(float(value), 4), "target": f"{cmp} {limit}", "pass": bool(ok)})

    clean = rows["noise_free"]
    first = [r for r in clean if r["view_deg"][1] <= 30]
    for m, limit in NORMAL_TARGETS:
        sel = [r for r in first if np.isclose(r["m"], m)]
        worst = max(sel, key=lambda r: r["normal_deg"])
        target("specular normal median error (deg), worst model", f"m = {m}, view <= 30 deg ({worst['model']})",
               worst["normal_deg"], limit)
    for m, limit in M_TARGETS:
        sel = [r for r in first if np.isclose(r["m"], m)]
        worst = max(sel, key=lambda r: r["m_err"])
        target("m (alpha) median relative error, worst model", f"m = {m}, view <= 30 deg ({worst['model']})",
               worst["m_err"], limit)
    resolved = [r for r in clean if r["m"] >= 0.1 - 1e-9 and r["view_deg"][1] <= 60]
    target("fraction valid", "m >= 0.1, view <= 60 deg, all models",
           sum(r["valid"] * r["pixels"] for r in resolved) / sum(r["pixels"] for r in resolved), 0.95, ">=")
    narrow = [r for r in clean if r["m"] <= 0.05 + 1e-9]
    target("fraction flagged low confidence", "m <= 0.05, all models",
           sum(r["low_confidence"] * r["pixels"] for r in narrow) / sum(r["pixels"] for r in narrow), 0.95, ">=")
    for label, key in (("noise-free", "noise_free"), ("1 % sensor noise", "sensor_1pct")):
        rough = [r for r in rows[key] if r["m"] >= 0.2 - 1e-9]
        target(f"lobe shape identified, {label}", "m >= 0.2, view <= 60 deg, all models",
               sum(r["shape_identified"] * r["pixels"] for r in rough) / sum(r["pixels"] for r in rough), 0.90,
               ">=")
        for dist in ("beckmann", "ggx"):
            sel = [r for r in rough if r["distribution"] == dist]
            target(f"m median relative error with the shape estimated, {label}",
                   f"{dist} lobes, m >= 0.2 (assuming Beckmann: "
                   f"{np.median([r['m_err_beckmann'] for r in sel]):.3f})",
                   np.median([r["m_err_shape"] for r in sel]), 0.03)
    # where the lobe's tail can be told at all: identification against sensor noise
    sweep = []
    for level in (0.0, 0.001, 0.003, 0.01):
        got = rows["noise_free"] if level == 0 else (rows["sensor_1pct"] if level == 0.01 else
                                                     summarise(measure(layout, photos=photos, noise=level)))
        for lo in (0.2, 0.3, 0.5):
            sel = [r for r in got if np.isclose(r["m"], lo)]
            patches = [(r["lobe_tail"] > 0.5) == (r["distribution"] == "ggx") for r in sel]
            sweep.append({"noise": level, "m": lo, "identified": round(
                sum(r["shape_identified"] * r["pixels"] for r in sel) / sum(r["pixels"] for r in sel), 3),
                "patches_identified": round(float(np.mean(patches)), 3)})
    # the anisotropic case: a Beckmann lobe (height-correlated Smith, exact Fresnel) with m = (0.1, 0.3)
    from lightstage.tools.validation.renderer import FAMILY
    an = measure(layout, materials=FAMILY[:1], roughness=(0.1,), views=((0, 20),), anisotropy=3.0,
                 pattern_set="anisotropic", pixels=pixels)
    mk = an.scene.material >= 0
    tangent = float(np.median(angle_deg(an.maps["tangent"][mk], an.scene.tangent[mk], axis=True)))
    m1 = float(np.nanmedian(np.abs(an.maps["beckmann_m1"][mk] / 0.1 - 1)))
    m2 = float(np.nanmedian(np.abs(an.maps["beckmann_m2"][mk] / 0.3 - 1)))
    target("anisotropic tangent median error (deg)", "Beckmann m = (0.1, 0.3), view <= 20 deg", tangent, 3.0)
    target("anisotropic m1, m2 median relative error (worse of the two)", "Beckmann m = (0.1, 0.3), view <= 20 deg",
           max(m1, m2), 0.10)
    return targets, {"rows": rows, "specular_noise_1pct": round(noisy.specular_noise, 4), "shape_vs_noise": sweep,
                     "anisotropic": {"tangent_deg": round(tangent, 3), "m1_err": round(m1, 4),
                                     "m2_err": round(m2, 4)}}


def _print_independent(layout, result) -> None:
    print("lobe shape identified against sensor noise (pixels / patch medians): " + ", ".join(
        f"{r['noise'] * 100:g} % m={r['m']}: {r['identified']:.2f} / {r['patches_identified']:.2f}"
        for r in result["shape_vs_noise"]), file=sys.stderr)
    a = result["anisotropic"]
    print(f"anisotropic (m = 0.1, 0.3): tangent {a['tangent_deg']:.2f} deg, m1 {a['m1_err']:.3f}, m2 {a['m2_err']:.3f}",
          file=sys.stderr)
    print(f"\nindependent renderer, {layout.name} ({layout.n} lights); 1 % sensor noise = "
          f"{result['specular_noise_1pct']:.3f} relative noise of S[full]", file=sys.stderr)
    head = (f"{'model':28s} {'m':>4s} {'view':>7s} {'normal':>7s} {'uncorr':>7s} {'m err':>6s} {'shape':>6s} "
            f"{'as B':>6s} {'m unc':>6s} {'albedo':>6s} {'valid':>5s} {'tail':>5s} {'id':>4s}")
    for key, rows in result["rows"].items():
        print(f"-- {key}", file=sys.stderr)
        print(head, file=sys.stderr)
        for r in rows:
            print(f"{r['model']:28s} {r['m']:4.2f} {r['view_deg'][0]:3.0f}-{r['view_deg'][1]:<3.0f} "
                  f"{r['normal_deg']:7.3f} {r['normal_uncorrected_deg']:7.3f} {r['m_err']:6.3f} "
                  f"{r['m_err_shape']:6.3f} {r['m_err_beckmann']:6.3f} {r['m_uncertainty_rel']:6.3f} "
                  f"{r['albedo_err']:6.3f} {r['valid']:5.2f} {r['lobe_tail']:5.2f} {r['shape_identified']:4.2f}",
                  file=sys.stderr)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--layout", default="even", help="layout of the own-simulator table")
    ap.add_argument("--independent-layouts", default="even,even:350",
                    help="comma-separated layouts of the independent-renderer tables")
    ap.add_argument("--pixels", type=int, default=256, help="pixels per patch of the independent renderer")
    ap.add_argument("--skip-own", action="store_true")
    ap.add_argument("--skip-independent", action="store_true")
    args = ap.parse_args(argv)
    out = {"benchmark": "accuracy"}
    targets = []
    if not args.skip_own:
        layout = layout_from_spec(args.layout)
        own, table, noise_table = own_simulator(layout, args.size)
        targets += [dict(t, renderer="own") for t in own]
        print(f"own simulator, {layout.name} ({layout.n} lights), {args.size}^2", file=sys.stderr)
        print(f"{'m bin':>14s} {'view':>9s} {'pixels':>7s} {'normal':>8s} {'m err':>7s} {'albedo':>7s} "
              f"{'valid':>6s}", file=sys.stderr)
        for r in table:
            print(f"{str(r['m']):>14s} {str(r['theta_deg']):>9s} {r['pixels']:7d} {r['normal_err_deg']:7.3f}d "
                  f"{r['m_rel_err']:7.3f} {r['albedo_rel_err']:7.3f} {r['valid_fraction']:6.2f}", file=sys.stderr)
        out["own"] = {"layout": layout.name, "lights": layout.n, "size": args.size, "bins": table,
                      "bins_1pct_noise": noise_table}
    if not args.skip_independent:
        out["independent"] = []
        for spec in args.independent_layouts.split(","):
            layout = layout_from_spec(spec.strip())
            ind, result = independent(layout, pixels=args.pixels)
            targets += [dict(t, renderer="independent") for t in ind]
            _print_independent(layout, result)
            out["independent"].append({"layout": layout.name, "lights": layout.n, **result})
    for t in targets:
        where = t["renderer"] + ("" if t["renderer"] == "own" else f" {t['layout']}")
        print(f"{'PASS' if t['pass'] else 'FAIL'} [{where}] {t['quantity']} ({t['condition']}): {t['measured']} "
              f"(target {t['target']})", file=sys.stderr)
    out["targets"] = targets
    out["all_pass"] = all(t["pass"] for t in targets)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
