"""Scenes with per-pixel ground truth, ray cast through a pinhole camera.

A :class:`Scene` holds, for every pixel, what the renderer needs and what the
estimators should recover: surface position and normal, tangent, diffuse
albedo (RGB), specular albedo coefficient rho_s, Beckmann roughness along the
tangent (m1) and bitangent (m2; equal for isotropic surfaces), and a mask.

Scenes (``make_scene(name, camera, **options)``):

* ``sphere``: one sphere, uniform material;
* ``plane``: a tilted square patch;
* ``heightfield``: a bumpy patch z = h(x, y) facing the camera;
* ``orange``: the seed's figure, a sphere with a dimpled peel (normal
  perturbation), orange diffuse, dielectric specular, spatially varying
  roughness;
* ``chart``: a grid of spheres with Beckmann m from 0.03 to 0.6, some
  anisotropic with known tangents;
* ``hdr``: a near-chrome sphere beside a velvet-dark one (exposure sets).

Lights are not occluded by other objects of the scene (only by the surface's
own horizon); the chart's spheres do not shadow each other.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from lightstage.messages.geometry import intrinsics_matrix, look_at_pose, pixel_rays


@dataclass(frozen=True)
class SimCamera:
    """The simulated camera: a pinhole from ``fov_deg``/``eye``/``target``, or
    explicit ``intrinsics`` (fx, fy, cx, cy) and ``pose_rows`` (16 values), with
    an optional lens ``distortion`` (messages/geometry.py). ``supersample`` s
    renders s x s rays per pixel (the scene's arrays are s times larger; the
    rig averages them back): edges and narrow highlights then integrate over
    the pixel as a sensor does, which sub-pixel calibration targets need."""

    width: int = 512
    height: int = 512
    fov_deg: float = 32.0
    eye: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    intrinsics: tuple = ()
    pose_rows: tuple = ()
    distortion: tuple = ()
    supersample: int = 1

    @property
    def K(self) -> np.ndarray:
        if self.intrinsics:
            return intrinsics_matrix(*self.intrinsics)
        f = (self.width / 2) / np.tan(np.radians(self.fov_deg) / 2)
        return intrinsics_matrix(f, f, self.width / 2, self.height / 2)

    @property
    def pose(self) -> np.ndarray:
        if self.pose_rows:
            return np.asarray(self.pose_rows, dtype=np.float64).reshape(4, 4)
        return look_at_pose(self.eye, self.target, self.up)

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, columns) of the rendered (supersampled) grid."""
        return self.height * self.supersample, self.width * self.supersample

    def rays(self) -> np.ndarray:
        """Unit world rays of the rendered grid (rows, columns, 3); read-only, the last camera's are kept
        (a calibration sequence renders many scenes through one camera)."""
        return _rays(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SimCamera":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    def to_dict(self) -> dict:
        d = {"width": self.width, "height": self.height, "fov_deg": self.fov_deg, "eye": list(self.eye),
             "target": list(self.target), "up": list(self.up)}
        for k in ("intrinsics", "pose_rows", "distortion"):
            if getattr(self, k):
                d[k] = list(getattr(self, k))
        if self.supersample != 1:
            d["supersample"] = self.supersample
        return d


@functools.lru_cache(maxsize=4)  # a supersampled scene needs its fine and its pixel rays: two cameras' worth
def _rays(cam: SimCamera) -> np.ndarray:
    rays = pixel_rays(cam.K, cam.pose, cam.height, cam.width, distortion=cam.distortion or None,
                      subsample=cam.supersample)
    rays.flags.writeable = False
    return rays


@dataclass
class Scene:
    name: str
    camera: SimCamera
    mask: np.ndarray  # (h, w) bool
    position: np.ndarray  # (h, w, 3)
    normal: np.ndarray  # (h, w, 3) unit, world frame
    tangent: np.ndarray  # (h, w, 3) unit, perpendicular to normal (direction of m1)
    diffuse_albedo: np.ndarray  # (h, w, 3)
    specular_albedo: np.ndarray  # (h, w) rho_s
    m1: np.ndarray  # (h, w) Beckmann m along the tangent
    m2: np.ndarray  # (h, w) along the bitangent
    #: refractive index of the specular Fresnel curve; None: per pixel, the dielectric whose normal-incidence
    #: reflectance is the pixel's rho_s, (1 + sqrt(rho_s)) / (1 - sqrt(rho_s)) (so rho_s = 0.9 behaves as metal)
    ior: float | None = None
    options: dict = field(default_factory=dict)
    segment: np.ndarray | None = None  # (h, w) int object id (chart: sphere index), -1 off the scene

    @property
    def view(self) -> np.ndarray:
        """Unit vectors from each pixel's surface point to the camera centre."""
        return -self.camera.rays()

    @property
    def anisotropic(self) -> np.ndarray:
        return self.mask & (np.abs(self.m1 - self.m2) > 1e-9)

    def view_angle(self) -> np.ndarray:
        """Angle (rad) between normal and view vector per pixel."""
        return np.arccos(np.clip(np.sum(self.normal * self.view, -1), -1, 1))


def _empty(cam: SimCamera):
    h, w = cam.grid
    return dict(mask=np.zeros((h, w), bool), position=np.zeros((h, w, 3)), normal=np.zeros((h, w, 3)),
                tangent=np.zeros((h, w, 3)), diffuse_albedo=np.zeros((h, w, 3)), specular_albedo=np.zeros((h, w)),
                m1=np.ones((h, w)), m2=np.ones((h, w)))


def _paint(s: dict, sel, *, position, normal, tangent, rho_d, rho_s, m1, m2) -> None:
    """Set the geometry and material of the pixels ``sel`` of an _empty() scene dict."""
    s["position"][sel] = position
    s["normal"][sel] = normal
    s["tangent"][sel] = tangent
    s["diffuse_albedo"][sel] = rho_d
    s["specular_albedo"][sel] = rho_s
    s["m1"][sel] = m1
    s["m2"][sel] = m2


def _orthonormal_tangent(n: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """normalize(hint - (hint.n) n), falling back to another axis where hint is parallel to n."""
    t = hint - np.sum(hint * n, -1, keepdims=True) * n
    bad = np.linalg.norm(t, axis=-1) < 1e-6
    if np.any(bad):
        alt = np.broadcast_to(np.array([0.0, 0.0, 1.0]), n.shape)[bad]
        t[bad] = alt - np.sum(alt * n[bad], -1, keepdims=True) * n[bad]
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def _ray_spheres(cam: SimCamera, centers: np.ndarray, radii: np.ndarray):
    """Nearest hit of every pixel ray with a set of spheres: (t, index) with t = inf for misses."""
    rays = cam.rays()
    o = np.asarray(cam.pose)[:3, 3]
    best_t = np.full(rays.shape[:2], np.inf)
    best_i = np.full(rays.shape[:2], -1)
    for i, (c, r) in enumerate(zip(centers, radii)):
        oc = o - c
        b = rays @ oc
        disc = b * b - (oc @ oc - r * r)
        hit = disc >= 0
        t = np.where(hit, -b - np.sqrt(np.where(hit, disc, 0.0)), np.inf)
        t = np.where(t > 1e-9, t, np.inf)
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_i = np.where(closer, i, best_i)
    return rays, o, best_t, best_i


def sphere(cam: SimCamera, *, radius=1.0, center=(0, 0, 0), m=0.2, m2=None, rho_s=0.04,
           rho_d=(0.5, 0.5, 0.5), tangent_axis=(0.0, 1.0, 0.0), ior=None) -> Scene:
    rays, o, t, idx = _ray_spheres(cam, np.array([center], float), np.array([radius], float))
    s = _empty(cam)
    hit = np.isfinite(t)
    X = o + rays * np.where(hit, t, 0)[..., None]
    n = (X[hit] - np.asarray(center, float)) / radius
    axis = np.broadcast_to(np.asarray(tangent_axis, float), n.shape)
    s["mask"] = hit
    _paint(s, hit, position=X[hit], normal=n, tangent=_orthonormal_tangent(n, np.cross(axis, n)), rho_d=rho_d,
           rho_s=rho_s, m1=m, m2=m if m2 is None else m2)
    return Scene("sphere", cam, ior=ior, options=dict(radius=radius, m=m, m2=m2, rho_s=rho_s), **s)


def plane(cam: SimCamera, *, tilt_deg=30.0, half_size=1.0, m=0.2, rho_s=0.04, rho_d=(0.5, 0.5, 0.5),
          ior=None) -> Scene:
    """A square patch through the origin, its normal tilted from +z about the x axis."""
    a = np.radians(tilt_deg)
    n0 = np.array([0.0, np.sin(a), np.cos(a)])
    u = np.array([1.0, 0.0, 0.0])
    w = np.cross(n0, u)
    rays = cam.rays()
    o = np.asarray(cam.pose)[:3, 3]
    denom = rays @ n0
    t = np.where(np.abs(denom) > 1e-9, -(o @ n0) / np.where(np.abs(denom) > 1e-9, denom, 1), np.inf)
    X = o + rays * np.where(np.isfinite(t), t, 0)[..., None]
    hit = np.isfinite(t) & (t > 0) & (np.abs(X @ u) <= half_size) & (np.abs(X @ w) <= half_size) & (denom < 0)
    s = _empty(cam)
    s["mask"] = hit
    _paint(s, hit, position=X[hit], normal=n0, tangent=u, rho_d=rho_d, rho_s=rho_s, m1=m, m2=m)
    return Scene("plane", cam, ior=ior, options=dict(tilt_deg=tilt_deg, m=m), **s)


def heightfield(cam: SimCamera, *, half_size=1.0, amplitude=0.08, bumps=12, m=0.2, rho_s=0.04,
                rho_d=(0.5, 0.5, 0.5), seed=0, ior=None) -> Scene:
    """A patch z = h(x, y), a sum of Gaussian bumps, facing +z (the default camera)."""
    rng = np.random.default_rng(seed)
    cx, cy = rng.uniform(-half_size, half_size, (2, bumps))
    width = rng.uniform(0.15, 0.35, bumps) * half_size
    amp = amplitude * rng.choice([-1.0, 1.0], bumps)

    def h_and_grad(x, y):
        dx, dy = x[..., None] - cx, y[..., None] - cy
        g = amp * np.exp(-(dx * dx + dy * dy) / (2 * width ** 2))
        return g.sum(-1), (-dx / width ** 2 * g).sum(-1), (-dy / width ** 2 * g).sum(-1)

    rays = cam.rays()
    o = np.asarray(cam.pose)[:3, 3]
    t = -o[2] / np.where(np.abs(rays[..., 2]) > 1e-9, rays[..., 2], -1e-9)
    for _ in range(8):  # fixed point: z(t) = h(x(t), y(t))
        X = o + rays * t[..., None]
        h, _, _ = h_and_grad(X[..., 0], X[..., 1])
        t = (h - o[2]) / rays[..., 2]
    X = o + rays * t[..., None]
    h, hx, hy = h_and_grad(X[..., 0], X[..., 1])
    n = np.stack([-hx, -hy, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    hit = (t > 0) & (np.abs(X[..., 0]) <= half_size) & (np.abs(X[..., 1]) <= half_size) & (np.sum(n * -rays, -1) > 0)
    s = _empty(cam)
    s["mask"] = hit
    _paint(s, hit, position=X[hit], normal=n[hit], rho_d=rho_d, rho_s=rho_s, m1=m, m2=m,
           tangent=_orthonormal_tangent(n[hit], np.broadcast_to([1.0, 0, 0], n[hit].shape).copy()))
    return Scene("heightfield", cam, ior=ior, options=dict(amplitude=amplitude, bumps=bumps, m=m, seed=seed), **s)


def _smooth_field(points: np.ndarray, rng: np.random.Generator, terms: int = 12) -> np.ndarray:
    """A smooth random scalar field on directions, in about [-1, 1] (sum of low-frequency cosines)."""
    k = rng.normal(size=(terms, 3)) * 2.5
    ph = rng.uniform(0, 2 * np.pi, terms)
    return np.cos(points @ k.T + ph).sum(-1) / np.sqrt(terms / 2)


#: pixels per chunk of the orange's dimples (their per-dimple terms take ~600 bytes a pixel)
DIMPLE_CHUNK = 1 << 18


def _dimpled(n: np.ndarray, v: np.ndarray, c: np.ndarray, size: np.ndarray, tree, dimple_depth: float):
    """The peel's normals at sphere normals ``n`` (p, 3) seen along ``v``, and each one's dimple depth in [0, ~1].

    Radial height (in sphere radii) h(p) = -depth * sum_i exp(-|p - c_i|^2 / 2 s_i^2) over the 6 nearest
    dimples c_i of sizes s_i: depressions. Its gradient, grad h = sum_i g_i (p - c_i) / s_i^2, tilts the
    normal: n' = normalize(n - grad_t h).
    """
    _, idx = tree.query(n, k=6)
    cc = c[idx]  # (p, k, 3)
    s2 = size[idx] ** 2
    diff = n[:, None, :] - cc
    g = dimple_depth * np.exp(-np.sum(diff * diff, -1) / (2 * s2))
    grad = np.sum((g / s2)[..., None] * diff, axis=1)
    grad -= np.sum(grad * n, -1, keepdims=True) * n
    n_pert = n - grad
    n_pert /= np.linalg.norm(n_pert, axis=-1, keepdims=True)
    # At the silhouette a dimple could tilt the normal away from the camera: keep the sphere's there.
    n_pert = np.where((np.sum(n_pert * v, -1) < 0.05)[:, None], n, n_pert)
    return n_pert, g.sum(1) / dimple_depth  # depth: 0 on the rim, ~1 at a dimple's centre


def orange(cam: SimCamera, *, radius=1.0, dimples=2500, dimple_depth=0.005, seed=7, ior=None) -> Scene:
    """The seed's figure: a plastic orange with a dimpled peel."""
    from scipy.spatial import cKDTree

    base = sphere(cam, radius=radius, m=0.2)
    rng = np.random.default_rng(seed)
    hit = base.mask
    n = base.normal[hit]
    c = rng.normal(size=(dimples, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    size = np.sqrt(4 * np.pi / dimples) * rng.uniform(0.35, 0.55, dimples)
    tree = cKDTree(c)
    v = base.view[hit]
    n_pert, depth = np.empty_like(n), np.empty(len(n))
    for start in range(0, len(n), DIMPLE_CHUNK):  # chunks: the per-dimple terms are (pixels, 6, 3) arrays
        part = slice(start, start + DIMPLE_CHUNK)
        n_pert[part], depth[part] = _dimpled(n[part], v[part], c, size, tree, dimple_depth)
    field = _smooth_field(n, rng)
    m = np.clip(0.24 + 0.07 * field + 0.05 * np.clip(depth, 0, 1), 0.12, 0.45)
    rho_s = np.clip(0.05 + 0.012 * _smooth_field(n, rng), 0.03, 0.08)
    tint = 1.0 + 0.08 * _smooth_field(n, rng)
    rho_d = np.stack([0.80 * tint, 0.34 * tint, 0.05 * tint], -1)
    # The stem scar: a small rough, darker, greenish patch at the top.
    stem = n[:, 1] > 0.985
    rho_d[stem] = (0.25, 0.22, 0.06)
    m[stem] = 0.5
    s = {k: getattr(base, k).copy() for k in ("mask", "position", "normal", "tangent", "diffuse_albedo",
                                               "specular_albedo", "m1", "m2")}
    s["normal"][hit] = n_pert
    s["tangent"][hit] = _orthonormal_tangent(n_pert, base.tangent[hit])
    s["diffuse_albedo"][hit] = np.clip(rho_d, 0, 1)
    s["specular_albedo"][hit] = rho_s
    s["m1"][hit] = m
    s["m2"][hit] = m
    return Scene("orange", cam, ior=ior, options=dict(dimples=dimples, seed=seed), **s)


#: The chart: (m1, m2, tangent angle in the image plane, deg). m2 = m1 is isotropic.
CHART = [
    (0.03, 0.03, 0), (0.04, 0.04, 0), (0.05, 0.05, 0), (0.075, 0.075, 0), (0.1, 0.1, 0),
    (0.125, 0.125, 0), (0.15, 0.15, 0), (0.2, 0.2, 0), (0.25, 0.25, 0), (0.3, 0.3, 0),
    (0.35, 0.35, 0), (0.4, 0.4, 0), (0.5, 0.5, 0), (0.6, 0.6, 0), (0.1, 0.3, 0),
    (0.1, 0.3, 45), (0.1, 0.3, 90), (0.05, 0.2, 30), (0.2, 0.4, 120), (0.15, 0.3, 60),
]


def chart(cam: SimCamera, *, rows=4, cols=5, spacing=0.44, radius=0.2, rho_s=0.05, rho_d=(0.35, 0.35, 0.35),
          entries=None, ior=None) -> Scene:
    """A grid of spheres; anisotropic ones have tangents along latitude circles of an in-plane axis."""
    entries = list(entries or CHART)[: rows * cols]
    centers = []
    for i in range(len(entries)):
        r, c = divmod(i, cols)
        centers.append(((c - (cols - 1) / 2) * spacing, ((rows - 1) / 2 - r) * spacing, 0.0))
    centers = np.array(centers)
    rays, o, t, idx = _ray_spheres(cam, centers, np.full(len(centers), radius))
    s = _empty(cam)
    hit = np.isfinite(t)
    X = o + rays * np.where(hit, t, 0)[..., None]
    for i, (m1, m2, ang) in enumerate(entries):
        sel = hit & (idx == i)
        n = (X[sel] - centers[i]) / radius
        # The tangent direction at the sphere's front is (cos a, sin a, 0) in the image
        # (world x right, y up): latitude circles about the in-plane axis perpendicular to it.
        a = np.radians(ang)
        axis = np.array([-np.sin(a), np.cos(a), 0.0])
        _paint(s, sel, position=X[sel], normal=n, tangent=_orthonormal_tangent(n, np.cross(axis, n)), rho_d=rho_d,
               rho_s=rho_s, m1=m1, m2=m2)
    s["mask"] = hit
    return Scene("chart", cam, ior=ior, options=dict(entries=[list(e) for e in entries], rows=rows, cols=cols),
                 segment=np.where(hit, idx, -1), **s)


def hdr(cam: SimCamera, *, spacing=1.1, radius=0.5, bright=(0.9, 0.2, 0.01), dark=(0.02, 0.3, 0.002), ior=None) -> Scene:
    """A dynamic-range test: a near-chrome sphere (rho_s 0.9, m 0.2, rho_d 0.01) beside a velvet-dark one
    (rho_s 0.02, m 0.3, rho_d 0.002). Under ``full`` the first is ~10^3 times brighter than the second's
    diffuse, and the gradient patterns leave parts of both darker still."""
    centers = np.array([[-spacing / 2, 0.0, 0.0], [spacing / 2, 0.0, 0.0]])
    rays, o, t, idx = _ray_spheres(cam, centers, np.full(2, radius))
    s = _empty(cam)
    hit = np.isfinite(t)
    X = o + rays * np.where(hit, t, 0)[..., None]
    for i, (rho_s, m, rho_d) in enumerate((bright, dark)):
        sel = hit & (idx == i)
        n = (X[sel] - centers[i]) / radius
        axis = np.broadcast_to(np.array([0.0, 1.0, 0.0]), n.shape)
        _paint(s, sel, position=X[sel], normal=n, tangent=_orthonormal_tangent(n, np.cross(axis, n)),
               rho_d=(rho_d,) * 3, rho_s=rho_s, m1=m, m2=m)
    s["mask"] = hit
    return Scene("hdr", cam, ior=ior, options=dict(bright=list(bright), dark=list(dark)),
                 segment=np.where(hit, idx, -1), **s)


SCENES = {"sphere": sphere, "plane": plane, "heightfield": heightfield, "orange": orange, "chart": chart, "hdr": hdr}


def make_scene(name: str, camera: SimCamera | None = None, **options) -> Scene:
    """Build a named scene for ``camera`` (default: 512 x 512 looking down -z from z = 4); the calibration
    targets ``charuco`` and ``fixture`` are in :mod:`.targets`."""
    from . import targets

    builders = {**SCENES, "charuco": targets.charuco, "fixture": targets.fixture}
    try:
        builder = builders[name]
    except KeyError:
        raise ValueError(f"unknown scene {name!r} (known: {', '.join(builders)})") from None
    return builder(camera or SimCamera(), **options)
