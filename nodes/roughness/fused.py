"""The estimator's per-pixel work as one compiled pass over a tile (numba).

:func:`estimate.estimate_maps` runs either this kernel (``kernel="fused"``,
the default) or the reference numpy path (``kernel="numpy"``,
``estimate._estimate_tile``), tile by tile. Both compute the same quantities
in the same order; this one reads each input pixel once and writes each
output pixel once, and computes the specular stages only where there is
specular signal: elsewhere every specular map is NaN by the numpy path's own
arithmetic (E[f] = m_f / m_1 with no m_1), and the kernel writes that
outcome. Without lens distortion it makes the view vectors itself
(``geometry.pixel_rays``' arithmetic, equal to the bit), where there is
specular signal only; with distortion (undistorting is iterative) they are
made with numpy, a tile at a time (:func:`needs_view`), the one temporary
the size of a tile (the numpy path makes ~60). Tests compare the two paths
on every map (tests/roughness/test_fused.py).

Arithmetic is float64 inside the kernel (float32 in the numpy path), so the
two agree within float32 rounding: a pixel sitting on a flag's threshold may
fall on either side of it.

Array contract of the kernel (:func:`prepare` makes its arguments once per
call): every input photograph is a read-only C-contiguous (h, w, c) float32
view (a mono (h, w) image as (h, w, 1), see :func:`uniform`); the outputs are
the full (h, w[, 3]) maps, written at ``rows`` only.
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.geometry import distortion_coefficients, ray_matrix

from .lut import OCTA_GRID, SHAPE_ITERATIONS, RoughnessLUT

#: Where :func:`prepare`'s tuple holds the kernel's modes, and the mode by which the kernel makes the view vectors.
PREPARED_MODES, MODE_OWN_RAYS = 10, 10
#: Moments the kernel reads, in this order (index -1 when the session lacks one).
MOMENTS = ("1", "x", "y", "z", "q0", "q1", "q2", "q-1", "q-2")
#: 2-D outputs, in the order of the kernel's ``out2`` tuple.
OUT2 = ("specular_albedo", "specular_albedo_coeff", "view_angle", "sigma", "beckmann_m", "ggx_alpha",
        "m_uncertainty", "lobe_tail", "lobe_tail_uncertainty", "confidence", "sigma1", "sigma2", "beckmann_m1",
        "beckmann_m2")
#: (h, w, 3) outputs, in the order of ``out3``.
OUT3 = ("specular_normal", "diffuse_normal", "tangent")


def _grid(g: np.ndarray) -> np.ndarray:
    """(first value, 1 / step, count) of a regular grid: what ``lut._locate`` reads of it."""
    return np.array([float(g[0]), float(1.0 / (g[1] - g[0])), len(g)], np.float64)


def packed_tables(lut: RoughnessLUT) -> tuple:
    """The tables in the kernel's layout (cached on the table object).

    cells [T, S, 2F + 6]: albedo_f (F), albedo_ggx_f (F), tail_beckmann, tail_ggx, tail_scatter, m, alpha,
    m_spread; members [T, S, F, 4]: shift_f, shift_f_spread, shift_ggx_f, shift_ggx_f_spread; shape [T, S, 2]:
    shape_d, shape_c; diffuse [129, 129, 4]: bias (3), irradiance; aniso [Ta, G, G, 2]: m1, m2.
    All float32, as the numpy path's stacked tables are.
    """
    cache = lut.__dict__.setdefault("_stack_cache", {})
    if "fused" in cache:
        return cache["fused"]
    f32 = np.float32
    F = len(lut.fresnel_f0)
    cols = [lut.albedo_f[k] for k in range(F)] + [lut.albedo_ggx_f[k] for k in range(F)] + \
        [lut.tail_beckmann, lut.tail_ggx, lut.tail_scatter, lut.m, lut.alpha, lut.m_spread]
    cells = np.ascontiguousarray(np.stack(cols, -1), f32)
    members = np.ascontiguousarray(np.stack([np.moveaxis(getattr(lut, n), 0, -1) for n in
                                             ("shift_f", "shift_f_spread", "shift_ggx_f", "shift_ggx_f_spread")], -1),
                                   f32)
    shape = np.ascontiguousarray(np.stack([lut.shape_d, lut.shape_c], -1), f32)
    diffuse = np.ascontiguousarray(np.concatenate([lut.diffuse_bias, lut.diffuse_irradiance[..., None]], -1), f32)
    if lut.aniso_m1 is not None:
        aniso = np.ascontiguousarray(np.stack([lut.aniso_m1, lut.aniso_m2], -1), f32)
        aniso_grids = np.concatenate([_grid(lut.aniso_theta), _grid(lut.aniso_grid)])
    else:
        aniso, aniso_grids = np.full((2, 2, 2, 2), np.nan, f32), np.array([0.0, 1.0, 2, 0.0, 1.0, 2])
    grids = np.concatenate([_grid(lut.theta), _grid(lut.sigma_grid), _grid(OCTA_GRID), aniso_grids])
    packed = (cells, members, shape, diffuse, aniso, grids, np.asarray(lut.fresnel_f0, np.float64),
              np.asarray(lut.resolved_sigma, np.float64))
    cache["fused"] = packed
    return packed


def uniform(arrays: list[np.ndarray]):
    """The photographs as one numba list of read-only (h, w, c) float32 arrays, without copying where possible.

    One element type, whatever the session (so the kernel is compiled once, for any number of patterns): all
    read-only (a read-only view of a writable array is free) and C-contiguous (a strided array is copied, as
    is one of another dtype: the only copies made).
    """
    from numba.typed import List

    out = List()
    for a in arrays:
        if a.dtype != np.float32:
            a = a.astype(np.float32)  # as the numpy path converts each tile
        if a.ndim == 2:
            a = a[..., None]
        v = np.ascontiguousarray(a).view()
        v.flags.writeable = False
        out.append(v)
    return out


def warm() -> None:
    """Compile the kernel now, for the one signature every session uses; numba caches it on disk.

    ``make install`` runs this, so no node compiles it (~30 s) in the middle of a session. Loops over no rows.
    """
    from .fused_kernel import kernel

    f32 = np.float32
    z2, z3, img = np.zeros((1, 1), f32), np.zeros((1, 1, 3), f32), uniform([np.zeros((1, 1), f32)])
    tables = (np.zeros((2, 2, 18), f32), np.zeros((2, 2, 6, 4), f32), np.zeros((2, 2, 2), f32),
              np.zeros((2, 2, 4), f32), np.zeros((2, 2, 2, 2), f32), np.zeros(15), np.zeros(6), np.zeros(2))
    kernel(img, img, 0, 0, 0, z3, np.zeros((3, 3)), np.zeros((1, 1)), np.zeros(9, np.int64), np.zeros(1, np.uint8), 0,
           np.zeros((1, 1), np.uint8), z2, np.zeros(11, np.int64), np.zeros(8), np.zeros((5, 2)), tables,
           (z2,) * len(OUT2), (z3,) * len(OUT3), np.zeros((1, 1, 1), f32), np.zeros((1, 1), np.uint8),
           np.zeros((1, 1), np.uint8))


def load(progress=None) -> bool:
    """Make the compiled kernel ready in this process; True if it had to be compiled (no cache on disk).

    Loading it from numba's on-disk cache takes ~1.1 s, most of it importing numba. An installation that never
    ran :func:`warm` (a wheel installed with pip, a cache directory that was cleared) compiles it here, ~30 s on
    2 cores, once: so
    ``progress(stage, done, total)``, if given, hears of stage ``kernel`` (0 of 1, then 1 of 1) and a wait
    shows as what it is, not as an estimate that does not start.
    """
    from .fused_kernel import kernel

    if kernel.signatures:
        return False
    if progress is not None:
        progress("kernel", 0, 1)
    warm()
    if progress is not None:
        progress("kernel", 1, 1)
    return bool(kernel.stats.cache_misses)


def diffuse_read(decode: np.ndarray, names) -> np.ndarray:
    """Which diffuse photographs (``decode``'s columns) the kernel reads, as uint8: those the moments 1, x, y, z
    weigh (the diffuse albedo and normal; without all of x, y, z, no diffuse normal: the moment 1 only). No map
    uses the others' moments (the second-order patterns'), so they are never read (``tools.bench.estimate``'s
    floor skips them too)."""
    rows = [names.index(m) for m in (("1", "x", "y", "z") if {"x", "y", "z"} <= set(names) else ("1",))]
    return np.ascontiguousarray((decode[rows] != 0).any(axis=0), np.uint8)


def prepare(cap, available: list[str], decode: np.ndarray, names, lut: RoughnessLUT, maps: dict, *,
            do_normals: bool, do_rough: bool, do_aniso: bool, min_confidence: float) -> tuple:
    """The kernel's arguments but the rows, made once per ``estimate_maps`` call (the maps are written in place).

    Nothing here is copied per tile: the photographs (see :func:`uniform`), the saturation mask and the HDR scale
    map are made kernel-ready once (a copy only where they are not already C-contiguous of the kernel's dtype).
    """
    from .estimate import FLAGS, HARD_FLAGS, MODEL_SCALE, SOFT_FLAGS, TAIL_MARGIN, GRAZING_DEG

    dummy2 = np.zeros((1, 1), np.float32)
    dummy3 = np.zeros((1, 1, 3), np.float32)
    albedo = maps["diffuse_albedo"]
    sat = np.zeros((1, 1), np.uint8) if cap.saturated is None else np.ascontiguousarray(
        cap.saturated.view(np.uint8) if cap.saturated.dtype == np.bool_ else cap.saturated.astype(np.uint8))
    noise = cap.noise if cap.noise and cap.noise.get("dn_per_unit", 0) > 0 else None
    if noise is None:
        noise_k, noise_e, noise_floor = np.zeros((1, 1), np.float32), 0.0, 0.0
    else:
        noise_k = np.full((1, 1), noise["dn_per_unit"], np.float32) if cap.scale_map is None else \
            np.ascontiguousarray(cap.scale_map, np.float32)
        noise_e = float(noise.get("e_per_dn", 0.0))
        noise_floor = 2 * (noise.get("read_noise_dn", 0.0) ** 2 + noise.get("quantization_dn", 0.0) ** 2)
    # without lens distortion the kernel makes the view vectors itself, for the pixels with specular signal only
    own_rays = not distortion_coefficients(cap.distortion).any()
    rays = ray_matrix(cap.K, cap.pose) if own_rays else np.zeros((3, 3))
    modes = np.array([do_normals, do_rough, do_aniso, lut.method == "trace", cap.saturated is not None,
                      noise is not None, noise is not None and cap.scale_map is not None,
                      cap.linearity == "nonlinear", SHAPE_ITERATIONS, int(HARD_FLAGS), own_rays], np.int64)
    params = np.array([min_confidence, lut.resid_limit, TAIL_MARGIN, MODEL_SCALE["m_rel"],
                       MODEL_SCALE["normal_deg"], GRAZING_DEG, noise_e, noise_floor], np.float64)
    soft = np.array([[FLAGS[k], f] for k, f in SOFT_FLAGS.items()], np.float64)
    return (uniform([cap.specular[p] for p in available]), uniform([cap.diffuse[p] for p in available]),
            cap.shape[1], rays, np.ascontiguousarray(decode, np.float64),
            np.array([names.index(m) if m in names else -1 for m in MOMENTS], np.int64), diffuse_read(decode, names),
            int(np.flatnonzero(decode[0])[0]), sat, noise_k, modes, params, soft, packed_tables(lut),
            tuple(maps.get(n, dummy2) for n in OUT2), tuple(maps.get(n, dummy3) for n in OUT3),
            albedo[..., None] if albedo.ndim == 2 else albedo, maps["flags"], maps["valid"])


def needs_view(prepared: tuple) -> bool:
    """Whether :func:`estimate_rows` needs the rows' view vectors: with lens distortion (undistorting is
    iterative, numpy's) and normals to estimate."""
    modes = prepared[PREPARED_MODES]
    return bool(modes[0]) and not modes[MODE_OWN_RAYS]


def estimate_rows(prepared: tuple, rows: slice, view: np.ndarray | None) -> None:
    """Every map of ``rows`` (the fused counterpart of ``estimate._estimate_tile``); ``view``: the rows' view
    vectors (h_rows, w, 3) where :func:`needs_view`, else None."""
    from .fused_kernel import kernel  # compiled once, then loaded from numba's cache

    spec, diff, width, rays, decode, idx, diff_read, i_full, sat, noise_k, modes, params, soft, tables, out2, out3, \
        albedo, flags, valid = prepared
    view = np.zeros((1, 1, 3), np.float32) if view is None else np.ascontiguousarray(view, np.float32)
    kernel(spec, diff, rows.start, rows.stop, width, view, rays, decode, idx, diff_read, i_full, sat, noise_k, modes,
           params, soft, tables, out2, out3, albedo, flags, valid)


if __name__ == "__main__":
    warm()
