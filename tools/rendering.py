"""Render reflectance maps with the Torrance-Sparrow model, and compare with photographs.

The maps become a :class:`~nodes.camera.sim.scenes.Scene` (normals, rho_d,
rho_s, Beckmann m) and go through the simulator's renderer, so a rendering
of ground-truth maps is the simulator's own photograph: one code path for
validation renderings (``lightstage render``), the demo's figure and reports.
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.layouts import Layout
from lightstage.nodes.camera.sim.render import render_emissions
from lightstage.nodes.camera.sim.scenes import Scene, SimCamera


class _MapCamera(SimCamera):
    """A camera given by K and pose (the maps' own), not by a field of view."""

    def __init__(self, K, pose, width, height):
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)
        object.__setattr__(self, "_K", np.asarray(K, float).reshape(3, 3))
        object.__setattr__(self, "_pose", np.asarray(pose, float).reshape(4, 4))

    @property
    def K(self):
        return self._K

    @property
    def pose(self):
        return self._pose


def scene_from_maps(maps: dict, K, pose, *, mask: np.ndarray | None = None, ior: float | None = None) -> Scene:
    """A renderable scene from estimated (or ground-truth) maps.

    ``ior`` None: each pixel's Fresnel curve follows its rho_s, as the simulator's does.

    Needs ``specular_normal``, ``beckmann_m``, ``specular_albedo_coeff`` and
    ``diffuse_albedo``; uses ``tangent``, ``beckmann_m1``/``beckmann_m2`` when
    present (anisotropic). Pixels outside ``mask`` (default: valid, finite) render black.
    """
    n = np.nan_to_num(np.asarray(maps["specular_normal"], np.float64))
    h, w = n.shape[:2]
    m = np.asarray(maps["beckmann_m"], np.float64)
    rho_s = np.asarray(maps["specular_albedo_coeff"], np.float64)
    rho_d = np.asarray(maps["diffuse_albedo"], np.float64)
    if rho_d.ndim == 2:
        rho_d = np.repeat(rho_d[..., None], 3, -1)
    if mask is None:
        mask = maps["valid"].astype(bool) if "valid" in maps else np.ones((h, w), bool)
    mask = mask & np.isfinite(m) & (m > 0) & np.isfinite(rho_s) & (np.linalg.norm(n, axis=-1) > 0.5)
    if "tangent" in maps and "beckmann_m1" in maps:
        t = np.nan_to_num(np.asarray(maps["tangent"], np.float64))
        m1, m2 = np.asarray(maps["beckmann_m1"], np.float64), np.asarray(maps["beckmann_m2"], np.float64)
        mask &= np.isfinite(m1) & np.isfinite(m2) & (np.linalg.norm(t, axis=-1) > 0.5)
    else:
        t = np.cross(n, [0.0, 1.0, 0.0])
        bad = np.linalg.norm(t, axis=-1) < 1e-6
        t[bad] = np.cross(n[bad], [1.0, 0.0, 0.0])
        m1 = m2 = m
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
    zero3 = np.zeros((h, w, 3))
    return Scene("maps", _MapCamera(K, pose, w, h), mask=mask, position=zero3, normal=np.where(mask[..., None], n, 0),
                 tangent=np.where(mask[..., None], t, 0), diffuse_albedo=np.where(mask[..., None], rho_d, 0),
                 specular_albedo=np.where(mask, rho_s, 0), m1=np.where(mask, m1, 1.0), m2=np.where(mask, m2, 1.0),
                 ior=ior)


def render_scene(scene: Scene, layout: Layout, emission: np.ndarray, *, polarization: str = "none") -> np.ndarray:
    """Radiance (h, w, 3) under one emission vector: D + S unpolarized, or through a polarizer."""
    D, S = render_emissions(scene, layout, np.asarray(emission, float)[None])
    D, S = D[0], S[0][..., None]
    if polarization == "none":
        return D + S
    if polarization == "parallel":
        return D / 2 + S
    if polarization == "cross":
        return D / 2
    raise ValueError(f"polarization must be none, cross or parallel, got {polarization!r}")


def olat_emission(layout: Layout, led: int) -> np.ndarray:
    """One LED at full drive, in the solid-angle units of the pattern emissions."""
    e = np.zeros(layout.n)
    e[led] = layout.weights[led]
    return e


def nearest_led(layout: Layout, direction) -> int:
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    scores = np.where(layout.present, layout.directions @ d, -np.inf)
    return int(np.argmax(scores))


def compare(rendering: np.ndarray, photo: np.ndarray, mask: np.ndarray) -> dict:
    """PSNR (peak = the photograph's 99.9th percentile) and relative RMSE inside ``mask``."""
    m = mask & np.all(np.isfinite(rendering), -1) & np.all(np.isfinite(photo), -1)
    if not m.any():
        return {"pixels": 0, "psnr_db": None, "relative_rmse": None}
    r, p = rendering[m], photo[m]
    mse = float(np.mean((r - p) ** 2))
    peak = float(np.percentile(p, 99.9)) or 1.0
    return {"pixels": int(m.sum()), "psnr_db": round(10 * np.log10(peak ** 2 / max(mse, 1e-30)), 3),
            "relative_rmse": round(float(np.sqrt(mse) / max(np.sqrt(np.mean(p ** 2)), 1e-30)), 6)}


def truth_maps(scene: Scene) -> dict:
    """The simulator's ground truth in the form of estimated maps (for rendering and reports)."""
    aniso = bool(np.any(scene.anisotropic))
    maps = {"specular_normal": scene.normal.astype(np.float32), "beckmann_m": scene.m1.astype(np.float32),
            "specular_albedo_coeff": scene.specular_albedo.astype(np.float32),
            "diffuse_albedo": scene.diffuse_albedo.astype(np.float32), "valid": scene.mask.astype(np.uint8)}
    if aniso:
        maps.update(tangent=scene.tangent.astype(np.float32), beckmann_m1=scene.m1.astype(np.float32),
                    beckmann_m2=scene.m2.astype(np.float32))
    return maps


def simulated_truth(sidecar: dict) -> Scene | None:
    """The simulated scene a maps folder was captured from (None for a real capture)."""
    from lightstage.nodes.camera.sim.scenes import make_scene
    desc = dict(sidecar.get("scene") or {})
    if not desc or sidecar.get("backend", "sim") != "sim":
        return None
    name = desc.pop("name", None)
    if not name:
        return None
    K = np.asarray(sidecar["intrinsics"]).reshape(3, 3)
    pose = np.asarray(sidecar["pose"]).reshape(4, 4)
    w = int(round(K[0, 2] * 2))
    h = int(round(K[1, 2] * 2))
    shape = next((e["shape"] for e in sidecar.get("files", {}).values() if "shape" in e), None)
    if shape:
        h, w = shape[0], shape[1]
    return make_scene(name, _MapCamera(K, pose, w, h), **desc)


def light_emission(layout: Layout, *, led: int | None = None, direction=None, pattern: str | None = None,
                   bit_depth: int = 16) -> tuple[Layout, np.ndarray, str]:
    """(layout, emission, label) for one LED, a point light direction, or a pattern of the layout."""
    if led is not None:
        if not 0 <= led < layout.n:
            raise ValueError(f"LED {led} is not in the layout (0..{layout.n - 1})")
        return layout, olat_emission(layout, led), f"led{led}"
    if direction is not None:
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        # a point light from that direction, as bright as an average LED of the layout
        point = Layout("point", d[None], np.array([layout.weights[layout.present].mean()]), np.ones(1),
                       np.ones(1, bool))
        return point, point.weights.copy(), "dir_" + "_".join(f"{x:+.2f}" for x in d)
    if pattern is not None:
        from lightstage.messages.patterns import compile_program
        prog = compile_program(layout, ["full"] + ([pattern] if pattern != "full" else []), bit_depth)
        return layout, prog.emission[prog.index(pattern)], f"pattern_{pattern}"
    raise ValueError("choose a light: an LED, a direction or a pattern")
