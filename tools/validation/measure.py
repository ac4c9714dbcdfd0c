"""The estimator measured on the independent renderer's photographs: per model, roughness and view bin.

:func:`measure` renders a :func:`~tools.validation.renderer.patch_scene`
under a layout's compiled program, optionally through the sensor model, runs
``estimate_maps`` (the roughness node's code path) and :func:`summarise`
compares every map with the scene's own truth.

Roughness errors are reported three ways: with the table of the lobe's true
distribution (``m_err``: Beckmann m for Beckmann lobes, GGX alpha for GGX
ones), with the distribution the ``lobe_tail`` map picked (``m_err_shape``),
and assuming Beckmann whatever the lobe (``m_err_beckmann``). The normal
error is also given for the plain half-vector normal normalize(r + v)
(``normal_uncorrected_deg``), the estimate before any table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.roughness import moments as mo
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut
from .renderer import FAMILY, PatchScene, Sensor, expose, patch_scene, render

ROUGHNESS = (0.05, 0.1, 0.2, 0.3, 0.5)
VIEWS = ((0, 30), (30, 60))


def angle_deg(a, b, axis=False):
    """Angle between unit vectors in degrees, accurate near 0 (atan2 of |a x b| and a.b)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.sum(a * b, -1)
    c = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(c, np.abs(d) if axis else d))


@dataclass
class Measured:
    scene: PatchScene
    maps: dict
    uncorrected: np.ndarray  # (h, w, 3) normalize(r + v)
    specular_noise: float  # median relative noise of S[full] over the object (0 noise-free)


def measure(layout, *, materials=FAMILY, roughness=ROUGHNESS, views=VIEWS, pattern_set="isotropic",
            noise: float = 0.0, pixels: int = 256, anisotropy: float = 1.0, led_radius_deg: float = 0.6,
            seed: int = 0, photos=None) -> Measured:
    """Render, (expose,) estimate. ``photos``: an earlier (scene, S, D) to reuse at another noise level."""
    program = compile_program(layout, SETS[pattern_set], 16)
    lut = get_lut(program, layout)
    if photos is None:
        scene = patch_scene(materials, roughness, views, pixels=pixels, anisotropy=anisotropy, seed=seed)
        S, D = render(scene, layout.directions, program.emission, led_radius_deg=led_radius_deg, seed=seed)
    else:
        scene, S, D = photos
    full = program.index("full")
    noise_model = scale = saturated = None
    spec_noise = 0.0
    if noise > 0:
        clean = S[full]
        S, D, noise_model, scale, saturated = expose(S, D, Sensor(noise=noise), full_index=full,
                                                     groups=scene.material, seed=seed + 1)
        spec_noise = float(np.median(np.abs(S[full] / clean - 1)) * 1.4826)  # robust std
    S = S.astype(np.float32)
    capture = Capture({p: S[i] for i, p in enumerate(program.patterns)},
                      {p: D[i].astype(np.float32) for i, p in enumerate(program.patterns)}, scene.K, scene.pose,
                      saturated=saturated, noise=noise_model, scale_map=scale)
    maps = estimate_maps(capture, program, lut).maps
    names, decode = program.decoder(program.patterns)
    E = mo.normalised(mo.decode_moments(S, decode, names))
    _, r = mo.mean_direction(E)
    return Measured(scene, maps, mo.normalize(r + scene.view.astype(np.float32)), spec_noise)


def render_once(layout, *, materials=FAMILY, roughness=ROUGHNESS, views=VIEWS, pattern_set="isotropic",
                pixels: int = 256, anisotropy: float = 1.0, led_radius_deg: float = 0.6, seed: int = 0):
    """The (scene, S, D) that :func:`measure` would render, for several noise levels of one rendering."""
    program = compile_program(layout, SETS[pattern_set], 16)
    scene = patch_scene(materials, roughness, views, pixels=pixels, anisotropy=anisotropy, seed=seed)
    S, D = render(scene, layout.directions, program.emission, led_radius_deg=led_radius_deg, seed=seed)
    return scene, S, D


def _median(x):
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def summarise(m: Measured) -> list[dict]:
    """One row per (material, roughness, view bin) of the scene."""
    sc, maps = m.scene, m.maps
    nerr = angle_deg(maps["specular_normal"], sc.normal)
    uerr = angle_deg(m.uncorrected, sc.normal)
    truth = sc.rough
    tail = maps["lobe_tail"]
    picked_ggx = np.nan_to_num(tail, nan=0.0) > 0.5
    rows = []
    for mi, mat in enumerate(sc.materials):
        own = maps["ggx_alpha"] if mat.distribution == "ggx" else maps["beckmann_m"]
        shaped = np.where(picked_ggx, maps["ggx_alpha"], maps["beckmann_m"])
        for r in np.unique(truth[sc.material == mi]):
            for vb, (lo, hi) in enumerate(sc.views):
                sel = (sc.material == mi) & np.isclose(truth, r) & (sc.view_bin == vb)
                if not sel.any():
                    continue
                rel = lambda est: _median(np.abs(est[sel] / truth[sel] - 1))  # noqa: E731
                rows.append({
                    "model": mat.name, "distribution": mat.distribution, "m": float(r), "view_deg": [lo, hi],
                    "pixels": int(sel.sum()),
                    "normal_deg": round(_median(nerr[sel]), 3),
                    "normal_uncorrected_deg": round(_median(uerr[sel]), 3),
                    "m_err": round(rel(own), 4), "m_err_shape": round(rel(shaped), 4),
                    "m_err_beckmann": round(rel(maps["beckmann_m"]), 4),
                    "m_uncertainty_rel": round(_median(maps["m_uncertainty"][sel] / truth[sel]), 4),
                    "albedo_err": round(_median(np.abs(maps["specular_albedo_coeff"][sel] / sc.f0[sel] - 1)), 4),
                    "valid": round(float(maps["valid"][sel].mean()), 3),
                    "low_confidence": round(float((maps["confidence"][sel] < 0.5).mean()), 3),
                    "shape_identified": round(float(np.mean(picked_ggx[sel] == (mat.distribution == "ggx"))), 3),
                    "lobe_tail": round(_median(tail[sel]), 3)})
    return rows
