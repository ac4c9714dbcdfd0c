"""Lookup tables from measured lobe statistics to model roughness, built by simulation.

sigma (the transverse spread of the specular lobe, see ``moments.py``) is not
the model's roughness: for a Torrance-Sparrow lobe sigma / m is about 1.39 at
normal view and falls with the view angle and with m. So the table is
indexed by (sigma, theta_v), and built the only honest way, by running the
*same* estimator on lobes simulated under the rig's *actual* layout and
quantised patterns, which also calibrates the discretisation bias.

Construction (:func:`build_lut`):

1. Grids: view angle theta_v in 0..85 deg (5 deg steps); Beckmann m (and GGX
   alpha) log-spaced in 0.01..1.0.
2. For every (theta_v, m) a deterministic quadrature of ``orientations``
   geometries (:func:`quadrature_geometry`): views v on a Fibonacci sphere,
   the same for every theta_v, and a normal n at theta_v from each, its
   azimuth on a golden-ratio sequence; so the tables average over where the
   lobe falls among the LEDs, reproducibly and smoothly in theta_v.
3. For each, the per-LED reflectance R_k = f_s(w_k, v) (n.w_k)+ of the model
   with rho_s = 1, the photographs I_p = sum_k R_k emission[p, k] and the
   decoded moments; also the lobe's true shape (b, d, c) in its incidence
   frame from all five second-order harmonics (``moments.lobe_shape``).
4. Shape tables: the mean elongation d and skew c of the Beckmann lobes,
   against their true sigma = sqrt(b). With them the three-pattern estimator
   removes the part of E[q] due to the lobe's shape, so sigma no longer
   depends on how an oblique lobe is oriented to the x, y, z axes
   (``moments.isotropic_sigma2_shaped``); five-pattern sets use the
   rotation-invariant trace of the lobe covariance instead.
5. The estimator (:meth:`RoughnessLUT.estimate_sigma2`, the same one the
   pixels go through) runs on every sample; per theta_v the mean sigma(m) is
   inverted on its monotone range onto a regular sigma grid (linear in log m);
   the lobe integral A = m_1, the off-specular shift angle(v, r) - 2 theta_v,
   the tail ratio g = (1 - |E[w]|) / sigma^2 and the spread of sigma across
   orientations are carried along the same grid, so one bilinear lookup in
   (theta_v, sigma) gives them all.
5b. Not one lobe but a family: Beckmann and GGX distributions, each with
   V-cavity and separable Smith shadowing (and, for the roughness tables
   only, none) times the exact and Schlick Fresnel curves, at six Fresnel
   members from F0 = 0.02 (water) to 1 (``FRESNEL_MEMBERS``). Step 5 runs for
   every member on a coarser quadrature (24 orientations, every other m,
   corrected against the full quadrature on ``REFERENCE``); m, alpha and the
   tail ratio keep the family's centre (midpoint) and half-range; the shift
   and the lobe integral are kept per Fresnel member (centre and half-range
   over its variants), so the estimator can pick the member from the data
   (S[full] / A_k = F0_k) and apply only the part of the shift the variants
   agree on. The two distributions' tail ratios tell Beckmann-like from
   GGX-like lobes (the fourth-order signal: for a narrow lobe 1 - |E[w]| =
   E[theta^2] / 2 - E[theta^4] / 24 + ..., while sigma^2 from the
   second-order patterns weighs E[theta^4] differently).
6. Lighting resolution: the estimated sigma of unresolved lobes (m <= 0.05,
   a lobe on one or two LEDs of a ~150-light sphere) is recorded; its 99th
   percentile per theta_v over the quadrature is the threshold below which a
   pixel is flagged as below resolution. The 99th percentile of the residual
   of resolved lobes sets the consistency limit.
7. Anisotropic variant (5 second-order patterns): forward (m1, m2) grid at
   theta_v 0..60 deg with golden-ratio tangent azimuths, inverted from the mean
   (sigma1, sigma2) onto a regular grid by Delaunay linear interpolation.

Tables are cached on disk (``$LIGHTSTAGE_CACHE_DIR`` or
``~/.cache/lightstage/lut``) keyed by the program hash (layout hash, pattern
set, quantised levels), the IOR, the LUT version and a hash of the code that
builds them (this module, ``messages.brdf``, ``moments``).
"""

from __future__ import annotations

import hashlib
import os
import secrets
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightstage.messages.brdf import DEFAULT_IOR, fresnel_dielectric, fresnel_factor, specular_cos, torrance_sparrow_cos
from lightstage.messages.patterns import MOMENT_FUNCTIONS, PatternProgram
from .moments import (ShapedSigma, decode_moments, dot, lobe_covariance, lobe_shape, mean_direction, normalize,
                      normalised, second_moment_tensor)

LUT_VERSION = "lut-10"
THETA_DEG = np.arange(0.0, 86.0, 5.0)
ROUGH = np.geomspace(0.01, 1.0, 56)
ANISO_THETA_DEG = np.arange(0.0, 61.0, 10.0)
ANISO_ROUGH = np.geomspace(0.02, 0.8, 22)
SIGMA_GRID = np.linspace(0.0, 0.75, 301)
ANISO_GRID = np.linspace(0.0, 0.6, 61)
UNRESOLVED_SPREAD = 0.10
MIN_UNRESOLVED_M = 0.05
SHAPE_ITERATIONS = 1
ORIENTATIONS = 48
#: The lobe family the tables are built over (``messages.brdf``): shadowing x Fresnel. The Fresnel members
#: span normal-incidence reflectances F0 from water (0.02) to metals (a dielectric of index 17 has F0 = 0.79
#: and a rise towards grazing like gold's; "flat" is the F0 -> 1 limit).
SHADOWING = ("vcavity", "smith")
FRESNEL_MEMBERS = (("dielectric", 1.33), ("dielectric", 1.5), ("dielectric", 2.0), ("dielectric", 3.5),
                   ("dielectric", 17.0), ("flat", 1.5))
#: At each F0: the shadowing models times the exact curve and Schlick's (the spread the tables record).
VARIANTS = tuple((sh, shape) for sh in SHADOWING for shape in ("exact", "schlick"))
#: The roughness tables also span no shadowing at all (G = 1, the bound every G lies under): how much
#: shadowing a surface has moves sigma(m) most for heavy-tailed lobes, and the data cannot tell it.
ROUGH_VARIANTS = VARIANTS + (("none", "exact"),)
FAMILY_ORIENTATIONS = 24
FAMILY_ROUGH = ROUGH[::2]
#: The member whose coarse-quadrature tables are checked against the full quadrature (shadowing, Fresnel, IOR).
REFERENCE = ("vcavity", "dielectric", 1.5)


def simulate_lobes(program: PatternProgram, directions: np.ndarray, weights: np.ndarray, v: np.ndarray,
                   n: np.ndarray, rough1, rough2=None, tangent=None, *, model: str = "beckmann",
                   ior: float = DEFAULT_IOR, shadowing=None, fresnel="dielectric", shape: bool = True) -> dict:
    """The decoded moments of simulated specular lobes (one per row of v, n), and their true shape.

    Returns E (normalised moments as the program decodes them), r, mu, A (= m_1,
    the lobe integral for rho_s = 1), and the lobe's true (b, d, c) from all five
    second-order harmonics summed over the LEDs (see ``moments.lobe_shape``).
    """
    R = specular_cos(directions[None], v[:, None], n[:, None], np.asarray(rough1)[:, None],
                     None if rough2 is None else np.asarray(rough2)[:, None],
                     tangent=None if tangent is None else tangent[:, None], model=model, ior=ior,
                     shadowing=shadowing, fresnel=fresnel)
    out = _decoded(program, R)
    if not shape:
        return out
    r = out["r"]
    Ra = R * weights
    with np.errstate(divide="ignore", invalid="ignore"):
        true = {q: (Ra @ MOMENT_FUNCTIONS[q](directions)) / Ra.sum(-1) for q in ("q0", "q1", "q2", "q-1", "q-2")}
    b, d, c = lobe_shape(second_moment_tensor(true), r, v)
    return dict(out, b=b, d=d, c=c)


def _decoded(program: PatternProgram, R: np.ndarray) -> dict:
    """E, r, mu and A of per-LED reflectances R (samples, n_leds) shown the program's patterns."""
    photos = (R @ program.emission.T).T  # (n_patterns, samples)
    mom = decode_moments(photos, program.decode, program.moments)
    E = normalised(mom)
    mu, r = mean_direction(E)
    return {"E": E, "r": r, "mu": mu, "A": mom["1"]}


def _monotone_inverse(sig: np.ndarray, rough: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Invert sigma(rough) (its increasing part from the smallest rough) onto ``grid`` (NaN outside)."""
    stop = len(sig)
    for i in range(1, len(sig)):
        if not sig[i] > sig[i - 1]:
            stop = i
            break
    return np.exp(np.interp(grid, sig[:stop], np.log(rough[:stop]), left=np.nan, right=np.nan))


def _on_grid(values_of_rough: np.ndarray, rough_of_sigma: np.ndarray, rough: np.ndarray) -> np.ndarray:
    """Carry a per-rough quantity onto the sigma grid through rough(sigma)."""
    return np.interp(np.log(rough_of_sigma), np.log(rough), values_of_rough, left=np.nan, right=np.nan)


@dataclass
class RoughnessLUT:
    """Tables indexed [theta_v index, sigma grid index] (see module docstring)."""

    key: str
    method: str  # "shaped" (three second-order patterns) or "trace" (five)
    theta: np.ndarray  # radians
    sigma_grid: np.ndarray
    shape_d: np.ndarray  # lobe elongation d against the true sigma
    shape_c: np.ndarray  # lobe skew c
    m: np.ndarray  # Beckmann m against the estimated sigma
    alpha: np.ndarray  # GGX alpha
    albedo_integral: np.ndarray  # A(m(sigma), theta): S_full / rho_s
    shift: np.ndarray  # off-specular shift (rad): angle(v, r) - 2 theta_v
    spread: np.ndarray  # relative std of sigma across rotations
    sigma_max: np.ndarray  # (theta,) largest sigma the table inverts
    resolved_sigma: np.ndarray  # (theta,) below: lobe narrower than the lighting resolves
    resid_limit: float
    aniso_theta: np.ndarray | None = None
    aniso_grid: np.ndarray | None = None
    aniso_m1: np.ndarray | None = None  # [theta, sigma1 index, sigma2 index]
    aniso_m2: np.ndarray | None = None
    # the lobe family's tables (see _family_tables): m's half-range, per-Fresnel-member shift and lobe integral
    m_spread: np.ndarray | None = None
    fresnel_f0: np.ndarray | None = None  # (F,) F0 of the Fresnel members
    shift_f: np.ndarray | None = None  # [member, theta, sigma]: Beckmann family, centre over shadowing
    shift_f_spread: np.ndarray | None = None  # half-range over shadowing
    albedo_f: np.ndarray | None = None
    shift_ggx_f: np.ndarray | None = None
    shift_ggx_f_spread: np.ndarray | None = None
    albedo_ggx_f: np.ndarray | None = None
    tail_beckmann: np.ndarray | None = None  # g = (1 - |E[w]|) / sigma^2 of Beckmann lobes
    tail_ggx: np.ndarray | None = None  # and of GGX lobes: heavier tails, larger g
    tail_scatter: np.ndarray | None = None  # std of g across lobe orientations (the LED discretisation)
    diffuse_irradiance: np.ndarray | None = None  # [polar, azimuth]: sum_k emission_full cos+ / pi
    diffuse_bias: np.ndarray | None = None  # [polar, azimuth, 3]: true normal minus measured mean direction
    forward: dict = field(default_factory=dict)  # raw forward statistics, for reports and tests

    @property
    def version(self) -> str:
        return f"{LUT_VERSION}:{self.key}"

    # ------------------------------------------------------------ the estimator

    def estimate_sigma2(self, E: dict, r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sigma^2 of the lobe (and a residual, NaN when the method has none), as the tables define it."""
        if self.method == "trace":
            s1, s2, _ = lobe_covariance(second_moment_tensor(E), r)
            return (s1 + s2) / 2, np.full_like(s1, np.nan)
        fit = ShapedSigma(r, v, E)
        theta = np.arccos(np.clip(dot(v, r), -1, 1)) * 0.5
        d = c = np.zeros_like(fit.k0)
        sigma2 = fit.sigma2(d, c)
        for _ in range(SHAPE_ITERATIONS):
            shape = self.lookup(np.sqrt(np.maximum(sigma2, 0)), theta, names=("shape_d", "shape_c"))
            d = np.nan_to_num(shape["shape_d"], nan=0.0).astype(sigma2.dtype, copy=False)
            c = np.nan_to_num(shape["shape_c"], nan=0.0).astype(sigma2.dtype, copy=False)
            sigma2 = fit.sigma2(d, c)
        return sigma2, fit.residual(d, c)

    # ------------------------------------------------------------ lookups

    def lookup(self, sigma: np.ndarray, theta: np.ndarray, names=("m", "alpha", "albedo_integral", "shift")):
        """Bilinear lookup of tables at (theta_v, sigma); NaN outside the table.

        A per-member table (F, T, S) gives (..., F): its value for every Fresnel member.
        """
        # theta beyond the table (grazing, flagged anyway) uses its last row
        out = _interp2(self._stacked(names), self.theta, theta, self.sigma_grid, sigma, clamp_a=True)
        res, j = {}, 0
        for name in names:
            width = 1 if getattr(self, name).ndim == 2 else len(getattr(self, name))
            res[name] = out[..., j] if width == 1 else out[..., j:j + width]
            j += width
        return res

    def lookup_members(self, sigma: np.ndarray, theta: np.ndarray, names, member: np.ndarray) -> dict:
        """Per-member tables (F, T, S) at (theta_v, sigma) and a continuous member index (...,).

        Only the two members that bracket each pixel's index are read (bilinear in
        (theta_v, sigma), linear between them): a third of what reading all six costs.
        """
        F = len(self.fresnel_f0)
        cache = self.__dict__.setdefault("_stack_cache", {})
        key = ("members",) + tuple(names)
        if key not in cache:  # rows (cell * F + member): one gather per corner and member for every table
            cache[key] = np.ascontiguousarray(
                np.stack([np.moveaxis(getattr(self, n), 0, -1).reshape(-1) for n in names], axis=-1),
                dtype=np.float32)
        stacked = cache[key]
        lo = np.clip(member.astype(np.intp), 0, F - 2)
        w = (member - lo).astype(np.float32)[..., None]
        a = _interp2(stacked, self.theta, theta, self.sigma_grid, sigma, clamp_a=True, rows_per_cell=F, row=lo)
        b = _interp2(stacked, self.theta, theta, self.sigma_grid, sigma, clamp_a=True, rows_per_cell=F, row=lo + 1)
        b -= a
        b *= w
        a += b
        return {name: a[..., j] for j, name in enumerate(names)}

    def per_theta(self, name: str, theta: np.ndarray) -> np.ndarray:
        i, w = _locate(self.theta, theta, clamp=True)
        tab = getattr(self, name)
        return tab[i] * (1 - w) + tab[i + 1] * w

    def _stacked(self, names) -> np.ndarray:
        """Tables side by side, (T * S, len(names)) float32: one gather per corner for all of them."""
        cache = self.__dict__.setdefault("_stack_cache", {})
        key = tuple(names)
        if key not in cache:
            cols = []
            for n in names:
                tab = getattr(self, n)
                cols += [tab.reshape(-1)] if tab.ndim == 2 else [t.reshape(-1) for t in tab]
            cache[key] = np.ascontiguousarray(np.stack(cols, axis=-1), dtype=np.float32)
        return cache[key]

    def diffuse_correct(self, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Remove the layout's bias from a measured diffuse mean direction; also its irradiance.

        Returns (normal, irradiance) where irradiance is what a white Lambertian
        surface with that normal receives from ``full`` (1 for a continuous sphere).
        """
        cache = self.__dict__.setdefault("_stack_cache", {})
        if "diffuse" not in cache:
            cache["diffuse"] = np.ascontiguousarray(
                np.concatenate([self.diffuse_bias.reshape(-1, 3), self.diffuse_irradiance.reshape(-1, 1)], 1),
                dtype=np.float32)
        a, b = octahedral(measured)
        tab = _interp2(cache["diffuse"], OCTA_GRID, a, OCTA_GRID, b, clamp_a=True, clamp_b=True)
        # The irradiance is read at the measured direction: it varies slowly, the bias is < 1 deg.
        n = normalize(measured + tab[..., :3])
        return n.astype(measured.dtype, copy=False), tab[..., 3].astype(measured.dtype, copy=False)

    def lookup_aniso(self, sigma1, sigma2, theta):
        """Anisotropic Beckmann (m1, m2) at (theta_v, sigma1, sigma2), trilinear; NaN outside."""
        if self.aniso_m1 is None:
            raise ValueError("this table has no anisotropic part (pattern set without q-1, q-2)")
        cache = self.__dict__.setdefault("_stack_cache", {})
        if "aniso" not in cache:
            cache["aniso"] = np.ascontiguousarray(np.stack([self.aniso_m1.ravel(), self.aniso_m2.ravel()], -1),
                                                  dtype=np.float32)
        tab = cache["aniso"]
        G = len(self.aniso_grid)
        ti, tw = _locate(self.aniso_theta, theta)
        ai, aw = _locate(self.aniso_grid, sigma1)
        bi, bw = _locate(self.aniso_grid, sigma2)
        base = (ti * G + ai) * G + bi
        out = 0.0
        for dt, wt in ((0, 1 - tw), (G * G, tw)):
            for da, wa in ((0, 1 - aw), (G, aw)):
                for db, wb in ((0, 1 - bw), (1, bw)):
                    out = out + tab.take((base + dt + da + db).ravel(), axis=0).reshape(base.shape + (2,)) * \
                        (wt * wa * wb)[..., None]
        return out[..., 0], out[..., 1]

    # ------------------------------------------------------------ persistence

    _ARRAYS = ("theta", "sigma_grid", "shape_d", "shape_c", "m", "alpha", "albedo_integral", "shift", "spread",
               "sigma_max", "resolved_sigma", "aniso_theta", "aniso_grid", "aniso_m1", "aniso_m2",
               "diffuse_irradiance", "diffuse_bias", "m_spread", "fresnel_f0", "shift_f", "shift_f_spread",
               "albedo_f", "shift_ggx_f", "shift_ggx_f_spread", "albedo_ggx_f", "tail_beckmann", "tail_ggx",
               "tail_scatter")

    def save(self, path: Path) -> None:
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        arrays.update({f"forward_{k}": v for k, v in self.forward.items()})
        # a name of this writer's own: processes sharing the cache (two graphs, a graph and `lightstage process`)
        # may build one table at once, and a shared name was gone, moved in place by one, when the other moved it
        tmp = path.with_name(f"{path.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp.npz")
        try:
            np.savez_compressed(tmp, key=np.array(self.key), method=np.array(self.method),
                                resid_limit=np.array(self.resid_limit), **arrays)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)  # (a disk that filled up leaves no temporary behind)

    @classmethod
    def load(cls, path: Path) -> "RoughnessLUT":
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        forward = {k[len("forward_"):]: data.pop(k) for k in list(data) if k.startswith("forward_")}
        return cls(key=str(data["key"]), method=str(data["method"]), resid_limit=float(data["resid_limit"]),
                   forward=forward, **{k: data.get(k) for k in cls._ARRAYS})


OCTA_GRID = np.linspace(-1.0, 1.0, 129)


def octahedral(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Octahedral coordinates (a, b) in [-1, 1]^2 of unit directions: no trigonometry, nearly even cells."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    s = 1.0 / (np.abs(x) + np.abs(y) + np.abs(z))
    a, b = x * s, y * s
    fold = z < 0  # the lower half folds over the diagonals
    fa = np.copysign(1 - np.abs(b), a)
    fb = np.copysign(1 - np.abs(a), b)
    np.copyto(a, fa, where=fold)
    np.copyto(b, fb, where=fold)
    return a, b


def octahedral_to_direction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    z = 1 - np.abs(a) - np.abs(b)
    fold = z < 0
    x = np.where(fold, np.copysign(1 - np.abs(b), a), a)
    y = np.where(fold, np.copysign(1 - np.abs(a), b), b)
    d = np.stack([x, y, z], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _build_diffuse(program: PatternProgram, dirs: np.ndarray):
    """Irradiance and mean-direction bias of a Lambertian normal under the program, on an octahedral grid."""
    ga, gb = np.meshgrid(OCTA_GRID, OCTA_GRID, indexing="ij")
    n = octahedral_to_direction(ga, gb).reshape(-1, 3)
    R = np.maximum(n @ dirs.T, 0) / np.pi
    photos = (R @ program.emission.T).T
    mom = decode_moments(photos, program.decode, program.moments)
    mean = np.stack([mom["x"], mom["y"], mom["z"]], -1)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    shape = ga.shape
    return mom["1"].reshape(shape), (n - mean).reshape(shape + (3,))


def _locate(grid: np.ndarray, x, *, clamp: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Cell index and weight of x on a regular grid.

    Outside the grid (or NaN) the weight is NaN, so lookups return NaN; with
    ``clamp`` the edge cell is used instead.
    """
    x = np.asarray(x)
    top = len(grid) - 1
    f = (x - float(grid[0])) * float(1.0 / (grid[1] - grid[0]))
    inside = None if clamp else (f >= -1e-6) & (f <= top + 1e-6)
    f = np.fmin(np.fmax(f, 0.0), top)  # fmax/fmin map NaN to the bound
    i = np.minimum(f.astype(np.intp), top - 1)  # the last cell also takes x == grid[-1] (w = 1)
    w = (f - i).astype(np.float32, copy=False)
    return i, (w if clamp else np.where(inside, w, np.float32(np.nan)))


def _interp2(stacked: np.ndarray, grid_a, a, grid_b, b, *, clamp_a: bool = False, clamp_b: bool = False,
             rows_per_cell: int = 1, row=None):
    """Bilinear interpolation of tables stacked as (len(grid_a) * len(grid_b), k): result (..., k).

    With ``rows_per_cell`` R, each grid cell holds R rows and ``row`` (an int array
    shaped like ``a``) picks one of them per point (per-member tables).
    """
    ai, aw = _locate(grid_a, a, clamp=clamp_a)
    bi, bw = _locate(grid_b, b, clamp=clamp_b)
    nb = len(grid_b)
    ai *= nb
    ai += bi
    base = ai.ravel()
    R = rows_per_cell
    if R != 1:
        base = base * R + np.asarray(row).ravel()
    shape = bi.shape + (stacked.shape[1],)
    c00 = stacked.take(base, axis=0).reshape(shape)
    c01 = stacked.take(base + R, axis=0).reshape(shape)
    base += nb * R
    c10 = stacked.take(base, axis=0).reshape(shape)
    base += R
    c11 = stacked.take(base, axis=0).reshape(shape)
    aw, bw = aw[..., None], bw[..., None]
    c01 -= c00
    c01 *= bw
    c00 += c01  # row a, interpolated along b
    c11 -= c10
    c11 *= bw
    c10 += c11  # row a + 1
    c10 -= c00
    c10 *= aw
    c00 += c10
    return c00


def fresnel_f0(fresnel: str, ior: float) -> float:
    """Normal-incidence reflectance of a Fresnel member (1 for the flat limit)."""
    return 1.0 if fresnel == "flat" else float(fresnel_dielectric(1.0, ior))


def quadrature_geometry(theta: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` view/normal pairs with the normal at ``theta`` from the view: a deterministic quadrature.

    v runs over a Fibonacci sphere (the same points for every theta, so tables are
    smooth in theta), the normal's azimuth about v over a golden-ratio sequence:
    together they sample where on the LED sphere a lobe falls and how it is turned.
    """
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    v = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    helper = np.where(np.abs(v[:, 2:]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = normalize(np.cross(helper, v))
    e2 = np.cross(v, e1)
    psi = 2 * np.pi * ((i * (np.sqrt(5.0) - 1) / 2) % 1.0)
    return v, np.cos(theta) * v + np.sin(theta) * (np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2)


def _forward(program, layout, model, count, rough, *, shape=False, **lobe) -> dict:
    """Simulated lobes for every (theta, rough, orientation); arrays shaped (T, M, count)."""
    T, M = len(THETA_DEG), len(rough)
    out = {"v": np.empty((T, M, count, 3))}
    for ti, th in enumerate(np.radians(THETA_DEG)):
        v, n = quadrature_geometry(th, count)
        vv, nn = np.repeat(v[None], M, 0).reshape(-1, 3), np.repeat(n[None], M, 0).reshape(-1, 3)
        res = simulate_lobes(program, layout.directions, layout.weights, vv, nn, np.repeat(rough, count),
                             model=model, shape=shape, **lobe)
        _store(out, ti, vv, res, T, M, count)
    return out


def _store(out: dict, ti: int, vv: np.ndarray, res: dict, T: int, M: int, count: int) -> None:
    """Row ``ti`` of (T, M, count) arrays from one view angle's simulated lobes (moments as ``E_<name>``)."""
    out["v"][ti] = vv.reshape(M, count, 3)
    for k, val in res.items():
        if isinstance(val, dict):
            for q, arr in val.items():
                out.setdefault(f"E_{q}", np.empty((T, M, count)))[ti] = arr.reshape(M, count)
        elif val is not None:
            tail = val.shape[1:]
            out.setdefault(k, np.empty((T, M, count) + tail))[ti] = val.reshape((M, count) + tail)


def _forward_curves(program, layout, model, count, rough, variants) -> list[list[dict]]:
    """Like :func:`_forward` for one distribution and several (shadowing, Fresnel curves) variants at once.

    ``variants``: (shadowing, [(fresnel, ior), ...]) each; returns, per variant, one result per curve. The
    geometry is made once per view angle, D G once per shadowing and F(v.h) / F(1) once per curve (they do not
    depend on each other), and each member only multiplies the two before decoding.
    """
    T, M = len(THETA_DEG), len(rough)
    outs = [[{"v": np.empty((T, M, count, 3))} for _ in curves] for _, curves in variants]
    dirs = layout.directions
    for ti, th in enumerate(np.radians(THETA_DEG)):
        v, n = quadrature_geometry(th, count)
        vv, nn = np.repeat(v[None], M, 0).reshape(-1, 3), np.repeat(n[None], M, 0).reshape(-1, 3)
        # the dot products by matrix products (no (samples, leds, 3) temporaries)
        n_l, v_l = nn @ dirs.T, vv @ dirs.T
        n_v = np.sum(nn * vv, -1, keepdims=True)
        inv = 1.0 / np.sqrt(np.maximum(2.0 + 2.0 * v_l, 1e-12))  # 1 / |l + v|
        v_h = (1.0 + v_l) * inv
        base = {sh: torrance_sparrow_cos(n_l, n_v, (n_l + n_v) * inv, v_h, np.repeat(rough, count)[:, None],
                                         model=model, shadowing=sh, fresnel="flat") for sh in dict.fromkeys(
                                             sh for sh, _ in variants)}
        factor = {curve: fresnel_factor(v_h, *curve) for curve in dict.fromkeys(c for _, cs in variants for c in cs)}
        for (sh, curves), row in zip(variants, outs):
            for curve, out in zip(curves, row):
                _store(out, ti, vv, _decoded(program, base[sh] * factor[curve]), T, M, count)
    return outs


def build_lut(program: PatternProgram, layout, *, orientations: int = ORIENTATIONS, ior: float = DEFAULT_IOR,
              key: str = "") -> RoughnessLUT:
    """Build every table for a compiled program on its layout (about five seconds on one core)."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _build_lut(program, layout, orientations=orientations, ior=ior, key=key)


def _member_tables(lut, f: dict, rough: np.ndarray) -> dict:
    """One member's tables (T, S) from its simulated lobes ``f`` (module docstring, 5.).

    rough (m or alpha), shift, A, the tail ratio g = (1 - |E[w]|) / sigma^2 and
    the std of g across orientations.
    """
    T, S = len(THETA_DEG), len(SIGMA_GRID)
    E = {k[2:]: v for k, v in f.items() if k.startswith("E_")}
    sigma = np.sqrt(np.maximum(lut.estimate_sigma2(E, f["r"], f["v"])[0], 0))
    shift = np.arccos(np.clip(np.sum(f["v"] * f["r"], -1), -1, 1)) - 2 * np.radians(THETA_DEG)[:, None, None]
    tail = (1 - np.linalg.norm(f["mu"], axis=-1)) / np.maximum(sigma ** 2, 1e-12)
    tabs = {k: np.full((T, S), np.nan) for k in ("rough", "shift", "A", "tail", "tail_scatter")}
    for ti in range(T):
        rough_of_s = _monotone_inverse(np.nanmean(sigma[ti], 1), rough, SIGMA_GRID)
        tabs["rough"][ti] = rough_of_s
        tabs["shift"][ti] = _on_grid(np.nanmean(shift[ti], 1), rough_of_s, rough)
        tabs["A"][ti] = _on_grid(np.nanmean(f["A"][ti], 1), rough_of_s, rough)
        tabs["tail"][ti] = _on_grid(np.nanmean(tail[ti], 1), rough_of_s, rough)
        tabs["tail_scatter"][ti] = _on_grid(np.nanstd(tail[ti], 1), rough_of_s, rough)
    return tabs


def _centre(stack: np.ndarray, axis) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint and half-range over ``axis``; NaN unless every member is defined (an edge would bias it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells: beyond every member's range
        ok = np.all(np.isfinite(stack), axis)
        lo, hi = np.nanmin(stack, axis), np.nanmax(stack, axis)
    return np.where(ok, (lo + hi) / 2, np.nan), np.where(ok, (hi - lo) / 2, np.nan)


def _family_tables(lut, program, layout, model) -> dict:
    """The family's tables for one distribution (module docstring, 5b.).

    Members are FRESNEL_MEMBERS x ROUGH_VARIANTS (shadowing, exact or Schlick curve).
    Returns (centre, half-range) over all members for rough, over the physical
    ones (VARIANTS) for the tail; per
    Fresnel member (F, T, S) the centre and half-range over its variants for
    the shift, and over its exact-curve variants for A (Schlick's curve is a
    renderer's shortcut, not a material: the albedo keeps the physical one);
    and the largest orientation scatter of g.
    """
    variants = [(sh, [(fr if shape == "exact" or fr == "flat" else "schlick", ior) for fr, ior in FRESNEL_MEMBERS])
                for sh, shape in ROUGH_VARIANTS]
    fwd = _forward_curves(program, layout, model, FAMILY_ORIENTATIONS, FAMILY_ROUGH, variants)
    columns = [[_member_tables(lut, f, FAMILY_ROUGH) for f in row] for row in fwd]  # per variant, every member
    grid = [[col[i] for col in columns] for i in range(len(FRESNEL_MEMBERS))]
    # The coarse quadrature's own error (up to ~6 % in m near m = 0.07) is measured on one reference member
    # against the full quadrature and removed from every member: the members differ by their model, not by
    # where their few lobes happened to fall among the LEDs.
    ref_f, ref_v = FRESNEL_MEMBERS.index(REFERENCE[1:]), ROUGH_VARIANTS.index((REFERENCE[0], "exact"))
    fine = _member_tables(lut, _forward_curves(program, layout, model, ORIENTATIONS, ROUGH,
                                               [(REFERENCE[0], [REFERENCE[1:]])])[0][0], ROUGH)
    coarse = grid[ref_f][ref_v]
    offset = {k: np.nan_to_num(fine[k] - coarse[k]) for k in ("rough", "shift", "A", "tail")}
    grid = [[{k: (t + offset[k] if k in offset else t) for k, t in m.items()} for m in row] for row in grid]
    stack = {k: np.stack([np.stack([m[k] for m in row]) for row in grid]) for k in grid[0][0]}  # (F, G, T, S)
    flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
    v = [ROUGH_VARIANTS.index(x) for x in VARIANTS]  # shift, A and the tail: physical shadowing only
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        scatter = np.nanmax(flat(stack["tail_scatter"][:, v]), 0)
    exact = [ROUGH_VARIANTS.index(x) for x in VARIANTS if x[1] == "exact"]
    return {"rough": _centre(flat(stack["rough"]), 0), "tail": _centre(flat(stack["tail"][:, v]), 0),
            "shift": _centre(stack["shift"], 1), "A": _centre(stack["A"][:, exact], 1), "tail_scatter": scatter}


def _resolution_threshold(sigma: np.ndarray) -> np.ndarray:
    """(T,) sigma below which a lobe may be narrower than the lighting resolves (module docstring, 6.).

    sigma: (T, M, orientations) of the base model. Lobes with m <= MIN_UNRESOLVED_M
    fall on one or two LEDs: their estimated sigma aliases anywhere from 0 up to
    about half the LED spacing, widest for the widest of them. The threshold is
    the 99th percentile of the estimates of the lobes with m in
    (MIN_UNRESOLVED_M / 1.4, MIN_UNRESOLVED_M] over the quadrature, smoothed
    over neighbouring view angles ([1, 2, 1] / 4: a tail statistic of a few
    hundred samples scatters by ~0.01 from row to row, the lighting's
    resolution does not).
    """
    rows = (ROUGH <= MIN_UNRESOLVED_M + 1e-12) & (ROUGH > MIN_UNRESOLVED_M / 1.4)
    raw = np.array([np.nanpercentile(sigma[ti][rows], 99) for ti in range(sigma.shape[0])])
    padded = np.concatenate([raw[:1], raw, raw[-1:]])
    return (padded[:-2] + 2 * padded[1:-1] + padded[2:]) / 4


def _build_lut(program, layout, *, orientations, ior, key) -> RoughnessLUT:
    T, S = len(THETA_DEG), len(SIGMA_GRID)
    method = "trace" if {"q-1", "q-2"} <= set(program.moments) else "shaped"
    fb = _forward(program, layout, "beckmann", orientations, ROUGH, shape=True, ior=ior)
    nan = lambda: np.full((T, S), np.nan)  # noqa: E731
    lut = RoughnessLUT(key=key or program.hash, method=method, theta=np.radians(THETA_DEG), sigma_grid=SIGMA_GRID,
                       shape_d=nan(), shape_c=nan(), m=nan(), alpha=nan(), albedo_integral=nan(), shift=nan(),
                       spread=nan(), sigma_max=np.zeros(T), resolved_sigma=np.zeros(T), resid_limit=np.inf)
    # 4. shape tables against the true sigma
    for ti in range(T):
        true_sigma = np.sqrt(np.maximum(np.nanmean(fb["b"][ti], 1), 0))
        rough_of_true = _monotone_inverse(true_sigma, ROUGH, SIGMA_GRID)
        lut.shape_d[ti] = _on_grid(np.nanmean(fb["d"][ti], 1), rough_of_true, ROUGH)
        lut.shape_c[ti] = _on_grid(np.nanmean(fb["c"][ti], 1), rough_of_true, ROUGH)
    # 5. the estimator on the base model's lobes: rotation spread, resolution, residual limit
    E = {k[2:]: v for k, v in fb.items() if k.startswith("E_")}
    sigma2, rb = lut.estimate_sigma2(E, fb["r"], fb["v"])
    sb = np.sqrt(np.maximum(sigma2, 0))
    lut.resolved_sigma = _resolution_threshold(sb)
    resid_ok = []
    for ti in range(T):
        mean_s = np.nanmean(sb[ti], 1)
        m_of_s = _monotone_inverse(mean_s, ROUGH, SIGMA_GRID)
        lut.spread[ti] = _on_grid(np.nanstd(sb[ti], 1) / np.maximum(mean_s, 1e-12), m_of_s, ROUGH)
        ok = (ROUGH > 2 * MIN_UNRESOLVED_M) & (ROUGH <= 0.6)
        resid_ok.append((rb[ti][ok] / np.maximum(sb[ti][ok] ** 2, 1e-12)).ravel())
    resid_ok = np.concatenate(resid_ok)
    if np.isfinite(resid_ok).any():
        lut.resid_limit = float(np.nanpercentile(resid_ok, 99)) * 1.5
    # 5b. the family, Beckmann and GGX: roughness and tail over all members, shift and A per Fresnel member
    fam = {model: _family_tables(lut, program, layout, model) for model in ("beckmann", "ggx")}
    lut.fresnel_f0 = np.array([fresnel_f0(fr, ior) for fr, ior in FRESNEL_MEMBERS])
    lut.m, lut.m_spread = fam["beckmann"]["rough"]
    lut.alpha = fam["ggx"]["rough"][0]
    lut.tail_beckmann, lut.tail_ggx = fam["beckmann"]["tail"][0], fam["ggx"]["tail"][0]
    lut.tail_scatter = np.fmax(fam["beckmann"]["tail_scatter"], fam["ggx"]["tail_scatter"])
    lut.shift_f, lut.shift_f_spread = fam["beckmann"]["shift"]
    lut.albedo_f = fam["beckmann"]["A"][0]
    lut.shift_ggx_f, lut.shift_ggx_f_spread = fam["ggx"]["shift"]
    lut.albedo_ggx_f, _ = fam["ggx"]["A"]
    # the tables of the base member (for reports and the plain lookups)
    i = FRESNEL_MEMBERS.index(("dielectric", ior)) if ("dielectric", ior) in FRESNEL_MEMBERS else 1
    lut.shift, lut.albedo_integral = lut.shift_f[i], lut.albedo_f[i]
    for ti in range(T):
        ok = np.isfinite(lut.m[ti])
        lut.sigma_max[ti] = SIGMA_GRID[ok].max() if ok.any() else 0.0
    lut.forward = {"rough": ROUGH, "theta_deg": THETA_DEG, "beckmann_sigma": sb, "beckmann_resid": rb,
                   "beckmann_A": fb["A"], "beckmann_true_sigma": np.sqrt(np.maximum(fb["b"], 0))}
    lut.diffuse_irradiance, lut.diffuse_bias = _build_diffuse(program, layout.directions)
    if method == "trace":
        _build_aniso(lut, program, layout, ior=ior)
    return lut


def _build_aniso(lut: RoughnessLUT, program, layout, *, ior: float, rotations: int = 10) -> None:
    from scipy.interpolate import griddata

    pairs = [(a, b) for i, a in enumerate(ANISO_ROUGH) for b in ANISO_ROUGH[i:]]
    m1 = np.array([p[0] for p in pairs])
    m2 = np.array([p[1] for p in pairs])
    T, G = len(ANISO_THETA_DEG), len(ANISO_GRID)
    tab1 = np.full((T, G, G), np.nan)
    tab2 = np.full((T, G, G), np.nan)
    gs1, gs2 = np.meshgrid(ANISO_GRID, ANISO_GRID, indexing="ij")
    P = len(pairs)
    for ti, th in enumerate(np.radians(ANISO_THETA_DEG)):
        v, n = quadrature_geometry(th, rotations)
        vv, nn = np.repeat(v[None], P, 0).reshape(-1, 3), np.repeat(n[None], P, 0).reshape(-1, 3)
        # tangents turned about n by a golden-ratio sequence over the pairs and orientations
        helper = np.where(np.abs(nn[:, 2:]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = normalize(np.cross(helper, nn))
        turn = np.pi * ((np.arange(len(nn)) * 0.6180339887498949) % 1.0)
        t = np.cos(turn)[:, None] * e1 + np.sin(turn)[:, None] * np.cross(nn, e1)
        res = simulate_lobes(program, layout.directions, layout.weights, vv, nn, np.repeat(m1, rotations),
                             np.repeat(m2, rotations), t, ior=ior)
        s1, s2, _ = lobe_covariance(second_moment_tensor(res["E"]), res["r"])
        s1 = np.nanmean(np.sqrt(np.maximum(s1, 0)).reshape(P, rotations), 1)
        s2 = np.nanmean(np.sqrt(np.maximum(s2, 0)).reshape(P, rotations), 1)
        # Mirrored samples (sigma2, sigma1) -> (m2, m1) close the hull over the diagonal, where
        # isotropic lobes (sigma1 ~ sigma2, LED noise either way) fall.
        pts = np.concatenate([np.stack([s1, s2], 1), np.stack([s2, s1], 1)])
        vals = np.log(np.concatenate([np.stack([m1, m2], 1), np.stack([m2, m1], 1)]))
        ok = np.all(np.isfinite(pts), 1)
        inv = griddata(pts[ok], vals[ok], (gs1, gs2), method="linear")
        tab1[ti], tab2[ti] = np.exp(inv[..., 0]), np.exp(inv[..., 1])
    lut.aniso_theta = np.radians(ANISO_THETA_DEG)
    lut.aniso_grid = ANISO_GRID
    lut.aniso_m1, lut.aniso_m2 = tab1, tab2


def _code_hash() -> str:
    """Of the code the tables come from (this module, the BRDF, the moments): a changed builder never
    reads a table the old one cached."""
    from lightstage.messages import brdf
    from . import moments
    h = hashlib.sha256()
    for mod in (__file__, brdf.__file__, moments.__file__):
        h.update(Path(mod).read_bytes())
    return h.hexdigest()[:10]


def cache_dir() -> Path:
    d = Path(os.environ.get("LIGHTSTAGE_CACHE_DIR") or Path.home() / ".cache" / "lightstage") / "lut"
    d.mkdir(parents=True, exist_ok=True)
    return d


def get_lut(program: PatternProgram, layout, *, ior: float = DEFAULT_IOR) -> RoughnessLUT:
    """The tables for ``program`` on ``layout``: from the disk cache, or built and cached."""
    if layout.hash != program.layout_hash:
        raise ValueError(f"program was compiled for layout {program.layout_hash}, not {layout.hash}")
    key = f"{program.hash}-ior{ior:g}-code{_code_hash()}"
    path = cache_dir() / f"{LUT_VERSION}-{key}.npz"
    if path.exists():
        try:
            return RoughnessLUT.load(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)  # a torn or stale cache entry: rebuild it
    lut = build_lut(program, layout, ior=ior, key=key)
    lut.save(path)
    return lut
