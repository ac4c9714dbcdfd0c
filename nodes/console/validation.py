"""The validation rendering the console shows beside a photograph: the maps rendered under one pattern.

The maps are rendered with the model they mean (:func:`messages.brdf.led_responses`: Torrance-Sparrow with
the tabulated Beckmann m, Lambert with the diffuse normal where there is one, distant LEDs) under
the emission the session's layout gives that pattern, and compared with what the separator made of the
photograph of that pattern (``diffuse + specular``: the unpolarised radiance, in the maps' own units):

    I(x) = sum_k E_k [rho_d(x) / pi (n_d . l_k)+  +  rho_s(x) f_s(l_k, v(x); n_s, m) (n_s . l_k)+]

This is a *consistency* check of a session, not a hold-out test: the estimator used this photograph (through
ratios with ``full``), so a perfect model reproduces it, and wrong normals, albedo or roughness, a model
that does not fit the material, a moved subject or a miscalibrated rig show up as structure in the
difference. The rendering runs at preview resolution (a strided view of the maps, cameras re-scaled to it).
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.brdf import ior_from_f0, led_responses
from lightstage.messages.colour import srgb_encode
from lightstage.messages.geometry import view_vectors

TILE_PX = 8192  # pixels per (pixels x LEDs) block: ~5 MB temporaries at 156 LEDs
DIFFERENCE_GAIN = 10.0  # the difference image shows 10 x |rendering - photograph| / white


def preview_camera(K, width: int, height: int, stride: int) -> np.ndarray:
    """Intrinsics of the ``image[::stride, ::stride]`` view of a ``width`` x ``height`` image.

    Preview pixel j (centre j + 1/2) is full-resolution pixel ``stride j`` (centre ``stride j + 1/2``), so
    u = stride u' + (1 - stride) / 2, and K' = S^-1 K with that affine map S.
    """
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    S = np.array([[stride, 0.0, (1 - stride) / 2], [0.0, stride, (1 - stride) / 2], [0.0, 0.0, 1.0]])
    return np.linalg.inv(S) @ K


def renderable(maps: dict) -> np.ndarray:
    """Pixels whose maps can be rendered: valid (where the maps say), finite roughness, albedo and normal."""
    m = np.asarray(maps["beckmann_m"])
    n = np.asarray(maps["specular_normal"])
    ok = np.isfinite(m) & (m > 0) & np.isfinite(np.asarray(maps["specular_albedo_coeff"]))
    ok &= np.all(np.isfinite(n), axis=-1) & (np.sum(np.nan_to_num(n) ** 2, axis=-1) > 0.25)
    ok &= np.all(np.isfinite(np.asarray(maps["diffuse_albedo"]).reshape(*m.shape, -1)), axis=-1)
    if "valid" in maps:
        ok &= np.asarray(maps["valid"]) > 0
    if "tangent" in maps and "beckmann_m1" in maps:
        ok &= np.isfinite(np.asarray(maps["beckmann_m1"])) & np.isfinite(np.asarray(maps["beckmann_m2"]))
        ok &= np.all(np.isfinite(np.asarray(maps["tangent"])), axis=-1)
    return ok


def render_maps(maps: dict, view: np.ndarray, directions: np.ndarray, emission: np.ndarray,
                mask: np.ndarray) -> np.ndarray:
    """Radiance (h, w, 3) of ``maps`` (arrays of one shape (h, w[, 3])) under distant LEDs along
    ``directions`` (n, 3) emitting ``emission`` (n,) sr of unit radiance, seen along ``view`` (h, w, 3,
    towards the camera); 0 outside ``mask``. The Fresnel curve of each pixel follows its rho_s (F0)."""
    h, w = mask.shape
    out = np.zeros((h * w, 3), np.float32)
    lit = np.flatnonzero(np.asarray(emission) > 0)
    idx = np.flatnonzero(mask.ravel())
    if lit.size == 0 or idx.size == 0:
        return out.reshape(h, w, 3)
    L = np.asarray(directions, np.float32)[lit]
    E = np.asarray(emission, np.float32)[lit]
    flat = {k: np.asarray(v).reshape(h * w, -1) for k, v in maps.items() if np.ndim(v) >= 2}
    n_s = flat["specular_normal"]
    n_d = flat.get("diffuse_normal", n_s)
    aniso = "tangent" in flat and "beckmann_m1" in flat
    rho_d = flat["diffuse_albedo"]
    v = np.asarray(view, np.float32).reshape(h * w, 3)
    for start in range(0, idx.size, TILE_PX):
        sel = idx[start:start + TILE_PX]
        rho_s = flat["specular_albedo_coeff"][sel, 0]
        if aniso:
            t, m1, m2 = flat["tangent"][sel], flat["beckmann_m1"][sel, 0], flat["beckmann_m2"][sel, 0]
        else:
            t, m1 = np.zeros((sel.size, 3), np.float32), flat["beckmann_m"][sel, 0]
            m2 = m1
        _, spec = led_responses(n_s[sel], v[sel], t, m1, m2, np.maximum(rho_s, 0), L,
                                ior=ior_from_f0(rho_s)[:, None].astype(np.float32),
                                anisotropic=aniso)
        nd = np.nan_to_num(n_d[sel]).astype(np.float32)
        diffuse = np.maximum(nd @ L.T, 0.0) @ E * np.float32(1 / np.pi)
        out[sel] = diffuse[:, None] * rho_d[sel] + (spec @ E)[:, None]
    return out.reshape(h, w, 3)


def compare(rendering: np.ndarray, photo: np.ndarray, mask: np.ndarray) -> dict:
    """Relative RMSE (RMS of the difference over the RMS of the photograph) and the mean ratio of the
    rendering to the photograph inside ``mask`` (a scale error shows as a ratio away from 1)."""
    if not mask.any():
        return {"pixels": 0, "relative_rmse": None, "ratio": None}
    r, p = rendering[mask].astype(np.float64), photo[mask].astype(np.float64)
    rms_p = float(np.sqrt(np.mean(p ** 2))) or 1e-30
    return {"pixels": int(mask.sum()), "relative_rmse": round(float(np.sqrt(np.mean((r - p) ** 2))) / rms_p, 4),
            "ratio": round(float(r.sum() / max(p.sum(), 1e-30)), 4)}


def images(rendering: np.ndarray, photo: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """8-bit RGB images of the photograph and the rendering at one exposure (the photograph's 99.5th
    percentile inside ``mask`` at white, sRGB-encoded), and of the difference: red where the rendering is
    brighter, blue where darker, ``DIFFERENCE_GAIN`` x |difference| / white."""
    inside = photo[mask]
    white = float(np.percentile(inside, 99.5)) if inside.size else 0.0
    white = white if white > 0 else 1.0

    def to8(x):
        return np.rint(np.clip(x, 0, 1) * 255).astype(np.uint8)

    diff = (rendering - photo).mean(axis=-1) / white * DIFFERENCE_GAIN
    signed = np.stack([np.clip(diff, 0, 1), np.zeros_like(diff), np.clip(-diff, 0, 1)], axis=-1)
    return {"photograph": to8(srgb_encode(np.clip(photo / white, 0, None)) * mask[..., None]),
            "rendering": to8(srgb_encode(np.clip(rendering / white, 0, None)) * mask[..., None]),
            "difference": to8(signed * mask[..., None])}


def validate(maps: dict, diffuse: np.ndarray, specular: np.ndarray, K, pose, distortion, directions,
             emission, width: int) -> tuple[dict, dict[str, np.ndarray]]:
    """The validation rendering of ``maps`` against one separated photograph (``diffuse``, ``specular``
    and the camera ``K``, ``pose``, ``distortion`` of the SeparatedFrame), at most ``width`` pixels wide.
    Returns (numbers, images)."""
    h, w = np.asarray(maps["beckmann_m"]).shape
    if np.shape(diffuse)[:2] != (h, w):
        raise ValueError(f"the photograph is {np.shape(diffuse)[1]}x{np.shape(diffuse)[0]}, the maps {w}x{h}")
    stride = max(1, int(np.ceil(w / width)))
    small = {k: np.asarray(v)[::stride, ::stride] for k, v in maps.items() if np.ndim(v) >= 2}
    mask = renderable(small)
    hs, ws = mask.shape
    view = view_vectors(preview_camera(K, w, h, stride), pose, hs, ws, distortion=distortion or None,
                        dtype=np.float32)
    rendering = render_maps(small, view, directions, emission, mask)
    d = np.asarray(diffuse, np.float32)[::stride, ::stride]
    s = np.asarray(specular, np.float32)[::stride, ::stride]
    photo = np.broadcast_to(d.reshape(hs, ws, -1), (hs, ws, 3)) + np.broadcast_to(s.reshape(hs, ws, -1),
                                                                                   (hs, ws, 3))
    photo = np.nan_to_num(photo)
    return compare(rendering, photo, mask), images(rendering, photo, mask)
