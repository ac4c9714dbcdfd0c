"""An independent renderer of polarized spherical-gradient photographs, for validation only.

Nothing here comes from the estimator's side (``messages.brdf``, the
simulator, the lookup tables): the reflectance is written in slope space, the
integration is Monte-Carlo over finite LED discs, and the model choices are
ones the tables do not make.

Reflectance (Walter et al. 2007; Heitz 2014), in the local frame (t, b, n) of
each pixel, h = (l + v) / |l + v|, slopes (s_t, s_b) = (-h_t / h_n, -h_b / h_n):

* Beckmann: D = exp(-(s_t^2 / a_t^2 + s_b^2 / a_b^2)) / (pi a_t a_b h_n^4)
* GGX:      D = 1 / (pi a_t a_b h_n^4 (1 + s_t^2 / a_t^2 + s_b^2 / a_b^2)^2)
* shadowing-masking: height-correlated Smith, G = 1 / (1 + L(v) + L(l)),
  with a = w_n / sqrt(a_t^2 w_t^2 + a_b^2 w_b^2) and
  L_Beckmann = (erf(a) - 1) / 2 + exp(-a^2) / (2 a sqrt(pi)),
  L_GGX = (sqrt(1 + 1 / a^2) - 1) / 2; or the V-cavity
  G = min(1, 2 h_n v_n / (v.h), 2 h_n l_n / (v.h)).
* Fresnel: exact, from the s and p amplitude coefficients of a complex
  relative index eta = n + i k (dielectrics: k = 0; conductors: gold,
  aluminium), or Schlick's F0 + (1 - F0)(1 - v.h)^5.
* f_s(l, v) (n.l) = F(v.h) D G / (4 n.v); diffuse Lambert rho_d / pi (n.l).

The specular albedo coefficient of the maps (rho_s) is the normal-incidence
reflectance F(1) here: the truth a material has, not a parameter of the
estimator's model.

Lights: each LED is a disc of angular radius ``led_radius_deg`` (seen from the
subject) emitting what the program's emission row says; the reflectance is
averaged over ``samples`` points of each disc, a sunflower pattern turned by
a random angle per LED (stratified Monte-Carlo).

Sensor (:func:`expose`): the parallel (D/2 + S) and cross (D/2) photographs get
Poisson shot noise, Gaussian read noise and quantisation to ``bits``, at an
exposure that puts the median object pixel of the parallel full-on photograph
at 1 / noise^2 electrons (``noise`` = its relative shot noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf


@dataclass(frozen=True)
class Material:
    """A microfacet specular lobe (see module docstring); ``eta`` complex for conductors."""

    name: str
    distribution: str  # "beckmann" | "ggx"
    shadowing: str = "smith"  # "smith" (height-correlated) | "vcavity"
    fresnel: str = "exact"  # "exact" | "schlick"
    eta: complex = 1.5

    @property
    def f0(self) -> float:
        """Reflectance at normal incidence: |(eta - 1) / (eta + 1)|^2."""
        return float(abs((self.eta - 1) / (self.eta + 1)) ** 2)


#: approximate complex refractive indices at 550 nm
GOLD = complex(0.43, 2.46)
ALUMINIUM = complex(0.96, 6.69)

#: The family the acceptance tests and the accuracy benchmark run on.
FAMILY = (
    Material("beckmann smith eta1.5", "beckmann"),
    Material("beckmann vcavity schlick1.5", "beckmann", "vcavity", "schlick"),
    Material("beckmann smith eta1.33", "beckmann", eta=1.33),
    Material("beckmann smith eta2.0", "beckmann", eta=2.0),
    Material("beckmann smith gold", "beckmann", eta=GOLD),
    Material("ggx smith eta1.5", "ggx"),
    Material("ggx smith schlick1.5", "ggx", fresnel="schlick"),
    Material("ggx smith aluminium", "ggx", eta=ALUMINIUM),
)


def fresnel(material: Material, cos_i: np.ndarray) -> np.ndarray:
    """Unpolarised reflectance at incidence cosine ``cos_i`` (see module docstring)."""
    c = np.clip(cos_i, 0.0, 1.0)
    if material.fresnel == "schlick":
        f0 = material.f0
        return f0 + (1.0 - f0) * (1.0 - c) ** 5
    if material.fresnel != "exact":
        raise ValueError(f"unknown Fresnel {material.fresnel!r}")
    eta = complex(material.eta)
    cos_t = np.sqrt(1.0 - (1.0 - c * c) / (eta * eta) + 0j)  # complex: total reflection, absorption
    rs = (c - eta * cos_t) / (c + eta * cos_t)
    rp = (eta * c - cos_t) / (eta * c + cos_t)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def _smith_lambda(distribution: str, a: np.ndarray) -> np.ndarray:
    a = np.maximum(a, 1e-7)
    if distribution == "ggx":
        return 0.5 * (np.sqrt(1.0 + 1.0 / (a * a)) - 1.0)
    return 0.5 * (erf(a) - 1.0) + np.exp(-a * a) / (2.0 * a * np.sqrt(np.pi))


def specular_cos(material: Material, l_local: np.ndarray, v_local: np.ndarray, a_t, a_b) -> np.ndarray:
    """f_s (n.l) for light and view directions in the local frame (..., 3) = (t, b, n) components.

    ``a_t``, ``a_b``: roughness along the tangent and bitangent (Beckmann m or
    GGX alpha), broadcasting with the directions' leading shape.
    """
    lt, lb, ln = l_local[..., 0], l_local[..., 1], l_local[..., 2]
    vt, vb, vn = v_local[..., 0], v_local[..., 1], v_local[..., 2]
    ht, hb, hn = lt + vt, lb + vb, ln + vn
    hlen = np.sqrt(ht * ht + hb * hb + hn * hn)
    hn_safe = np.where(hn > 1e-9, hn, 1e-9)
    st, sb = -ht / hn_safe, -hb / hn_safe
    e = (st / a_t) ** 2 + (sb / a_b) ** 2
    cos_h = hn_safe / np.maximum(hlen, 1e-12)
    if material.distribution == "beckmann":
        p22 = np.exp(-e) / (np.pi * a_t * a_b)
    elif material.distribution == "ggx":
        p22 = 1.0 / (np.pi * a_t * a_b * (1.0 + e) ** 2)
    else:
        raise ValueError(f"unknown distribution {material.distribution!r}")
    D = p22 / cos_h ** 4
    vh = (1.0 + lt * vt + lb * vb + ln * vn) / np.maximum(hlen, 1e-12)
    if material.shadowing == "smith":
        def a_of(wt, wb, wn):
            return wn / np.maximum(np.sqrt((a_t * wt) ** 2 + (a_b * wb) ** 2), 1e-12)
        G = 1.0 / (1.0 + _smith_lambda(material.distribution, a_of(vt, vb, vn))
                   + _smith_lambda(material.distribution, a_of(lt, lb, ln)))
    elif material.shadowing == "vcavity":
        G = np.minimum(1.0, 2.0 * cos_h * np.minimum(vn, ln) / np.maximum(vh, 1e-12))
    else:
        raise ValueError(f"unknown shadowing {material.shadowing!r}")
    out = fresnel(material, vh) * D * G / (4.0 * np.maximum(vn, 1e-9))
    return np.where((ln > 0) & (vn > 0) & (hn > 0), out, 0.0)


def disc_samples(directions: np.ndarray, radius_deg: float, samples: int, rng: np.random.Generator) -> np.ndarray:
    """(n_leds, samples, 3) unit directions spread evenly over each LED's disc (sunflower, turned per LED)."""
    d = np.asarray(directions, np.float64)
    if radius_deg <= 0 or samples <= 1:
        return d[:, None, :]
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(helper, d)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(d, e1)
    j = np.arange(samples) + 0.5
    rad = np.radians(radius_deg) * np.sqrt(j / samples)  # equal areas
    phi = j * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(0, 2 * np.pi, (len(d), 1))
    off = np.sin(rad)[None, :, None] * (np.cos(phi)[..., None] * e1[:, None] + np.sin(phi)[..., None] * e2[:, None])
    return np.cos(rad)[None, :, None] * d[:, None] + off


# ---------------------------------------------------------------- the test scene


@dataclass
class PatchScene:
    """An image of patches: each a (material, roughness, view-angle range), every pixel its own geometry.

    Arrays are per pixel, (h, w) or (h, w, 3); ``material`` indexes ``materials``.
    """

    materials: tuple
    K: np.ndarray
    pose: np.ndarray
    view: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    rough_t: np.ndarray
    rough_b: np.ndarray
    material: np.ndarray
    theta_deg: np.ndarray
    rho_d: float
    views: tuple  # the view-angle bins (lo, hi) in degrees
    view_bin: np.ndarray  # index into views

    @property
    def shape(self) -> tuple[int, int]:
        return self.material.shape

    @property
    def f0(self) -> np.ndarray:
        return np.array([m.f0 for m in self.materials])[self.material]

    @property
    def rough(self) -> np.ndarray:
        """The isotropic roughness (the mean of the two for anisotropic patches)."""
        return 0.5 * (self.rough_t + self.rough_b)


def _camera(width: int, height: int, focal_px: float, distance: float):
    K = np.array([[focal_px, 0.0, width / 2.0], [0.0, focal_px, height / 2.0], [0.0, 0.0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera on +z looking at the origin, image y down
    pose[:3, 3] = (0.0, 0.0, distance)
    return K, pose


def _view_vectors(K, pose, height, width) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    world = cam @ pose[:3, :3].T
    return -world / np.linalg.norm(world, axis=-1, keepdims=True)


def _unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def patch_scene(materials=FAMILY, roughness=(0.05, 0.1, 0.2, 0.3, 0.5), views=((0, 30),), *, anisotropy=1.0,
                pixels=256, width=64, rho_d=0.05, seed=0) -> PatchScene:
    """Patches for every (material, roughness, view bin), ``pixels`` each, ``width`` pixels per image row.

    Within a patch the view angle is stratified over its bin and the normal's
    azimuth about the view vector and the tangent's azimuth are spread evenly
    (golden-ratio sequences), so a patch samples how the lobe falls among the
    LEDs. ``anisotropy`` = roughness_b / roughness_t (1: isotropic).
    """
    rng = np.random.default_rng(seed)
    rows = -(-pixels // width)
    views = tuple(tuple(v) for v in views)
    combos = [(mi, r, vb) for mi in range(len(materials)) for r in roughness for vb in views]
    h, w = rows * len(combos), width
    K, pose = _camera(w, h, focal_px=8.0 * h, distance=3.0)
    view = _view_vectors(K, pose, h, w)
    n_px = rows * width
    j = np.arange(n_px)
    golden = (np.sqrt(5.0) - 1) / 2
    mat = np.empty((h, w), np.int16)
    rough = np.empty((h, w))
    theta = np.empty((h, w))
    phi = np.empty((h, w))
    psi = np.empty((h, w))
    view_bin = np.empty((h, w), np.int16)
    for p, (mi, r, (lo, hi)) in enumerate(combos):
        block = slice(p * rows, (p + 1) * rows)
        u = (rng.permutation(n_px) + 0.5) / n_px  # stratified in view angle, in random pixel order
        mat[block] = mi
        view_bin[block] = views.index((lo, hi))
        rough[block] = r
        theta[block] = (lo + (hi - lo) * u).reshape(rows, w)
        phi[block] = (2 * np.pi * ((j * golden + rng.uniform()) % 1.0)).reshape(rows, w)
        psi[block] = (np.pi * ((j * golden * golden + rng.uniform()) % 1.0)).reshape(rows, w)
    e1 = _unit(np.cross(view, [0.0, 1.0, 0.0]))
    e2 = np.cross(view, e1)
    th = np.radians(theta)[..., None]
    normal = np.cos(th) * view + np.sin(th) * (np.cos(phi)[..., None] * e1 + np.sin(phi)[..., None] * e2)
    normal = _unit(normal)
    a = _unit(np.cross(normal, e1))
    b = np.cross(normal, a)
    tangent = _unit(np.cos(psi)[..., None] * a + np.sin(psi)[..., None] * b)
    return PatchScene(tuple(materials), K, pose, view, normal, tangent, rough, rough * anisotropy, mat, theta,
                      float(rho_d), views, view_bin)


def render(scene: PatchScene, directions: np.ndarray, emission: np.ndarray, *, led_radius_deg: float = 0.6,
           samples: int = 12, seed: int = 0, tile: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Specular and diffuse radiance (n_patterns, h, w) of ``scene`` under each row of ``emission`` (sr).

    ``directions`` (n_leds, 3): unit directions of the LEDs from the subject.
    """
    rng = np.random.default_rng(seed)
    L = disc_samples(directions, led_radius_deg, samples, rng)  # (n, s, 3)
    n_leds, s = L.shape[:2]
    Lf = L.reshape(-1, 3)
    h, w = scene.shape
    flat = lambda a: a.reshape(h * w, *a.shape[2:])  # noqa: E731
    nrm, tan, view = flat(scene.normal), flat(scene.tangent), flat(scene.view)
    bit = np.cross(nrm, tan)
    at, ab, mat = flat(scene.rough_t), flat(scene.rough_b), flat(scene.material)
    spec = np.zeros((len(emission), h * w))
    diff = np.zeros((len(emission), h * w))
    E = np.asarray(emission, np.float64)
    for mi, material in enumerate(scene.materials):
        idx = np.flatnonzero(mat == mi)
        for k in range(0, len(idx), tile):
            px = idx[k:k + tile]
            frame = np.stack([tan[px], bit[px], nrm[px]], 1)  # (p, 3, 3): rows t, b, n
            l_loc = np.einsum("pij,lj->pli", frame, Lf)  # (p, n*s, 3)
            v_loc = np.einsum("pij,pj->pi", frame, view[px])[:, None, :]
            R = specular_cos(material, l_loc, v_loc, at[px, None], ab[px, None])
            R = R.reshape(len(px), n_leds, s).mean(-1)
            cos_l = np.maximum(l_loc[..., 2], 0.0).reshape(len(px), n_leds, s).mean(-1)
            spec[:, px] = E @ R.T
            diff[:, px] = E @ (cos_l.T * (scene.rho_d / np.pi))
    return spec.reshape(-1, h, w), diff.reshape(-1, h, w)


@dataclass(frozen=True)
class Sensor:
    """Shot, read and quantisation noise at a stated exposure (see module docstring)."""

    noise: float = 0.01  # relative shot noise of the median object pixel of the parallel full-on photograph
    read_e: float = 3.0
    bits: int = 12
    headroom: float = 4.0  # white level over that median pixel


def expose(specular: np.ndarray, diffuse: np.ndarray, sensor: Sensor, *, full_index: int = 0, groups=None,
           seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray, np.ndarray]:
    """Raw parallel and cross photographs in DN, separated again: (S, D, noise model, DN per unit, saturated).

    S = parallel - cross and D = 2 cross, back in radiance units. ``groups``
    (h, w) labels (e.g. the materials): each is exposed on its own median, as a
    gold patch and a black-paint patch would be photographed at their own
    exposures (an HDR merge in one image). The noise model and the per-pixel
    DN per unit are what a camera node reports (``Capture.noise``, ``Capture.scale_map``).
    """
    rng = np.random.default_rng(seed)
    parallel = diffuse / 2 + specular
    cross = diffuse / 2
    labels = np.zeros(parallel.shape[1:], np.int64) if groups is None else np.asarray(groups)
    ref = np.ones(parallel.shape[1:])
    for g in np.unique(labels):
        lit = (labels == g) & (parallel[full_index] > 0)
        ref[labels == g] = np.median(parallel[full_index][lit]) if lit.any() else 1.0  # background: any exposure
    # one conversion gain (e/DN) for the sensor; the exposure (units -> e) per group
    e_per_unit = 1.0 / (sensor.noise ** 2 * ref)
    white = (1 << sensor.bits) - 1
    e_per_dn = sensor.headroom / sensor.noise ** 2 / white
    dn_per_unit = e_per_unit / e_per_dn

    def shoot(radiance):
        electrons = rng.poisson(np.maximum(radiance, 0) * e_per_unit).astype(np.float64)
        electrons += rng.normal(0.0, sensor.read_e, radiance.shape)
        return np.clip(np.rint(electrons / e_per_dn), 0, white)

    par, cro = shoot(parallel), shoot(cross)
    saturated = np.any(par >= white, axis=0) | np.any(cro >= white, axis=0)
    S = ((par - cro) / dn_per_unit).astype(np.float32)
    D = (2 * cro / dn_per_unit).astype(np.float32)
    model = {"dn_per_unit": float(np.median(dn_per_unit)), "e_per_dn": e_per_dn,
             "read_noise_dn": sensor.read_e / e_per_dn, "quantization_dn": 1 / np.sqrt(12)}
    return S, D, model, dn_per_unit.astype(np.float32), saturated
