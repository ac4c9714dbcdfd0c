"""The reflectance model the maps' parameters mean.

Specular: Torrance-Sparrow microfacet BRDF

    f_s(l, v) = rho_s * D(h) * F(v.h) / F(1) * G(l, v, h) / (4 (n.l) (n.v))

with h = normalize(l + v); ``rho_s`` (the *specular albedo coefficient*) is
thus the specular reflectance at normal incidence (F0 of a dielectric:
0.04 for n = 1.5). Distributions:

* Beckmann, isotropic:  D = exp(-tan^2 t_h / m^2) / (pi m^2 cos^4 t_h)
* Beckmann, anisotropic (tangent frame t, b, n; h = (h_t, h_b, h_n)):
  D = exp(-((h_t/m1)^2 + (h_b/m2)^2) / h_n^2) / (pi m1 m2 h_n^4)
* GGX (Trowbridge-Reitz): D = a^2 / (pi (cos^2 t_h (a^2 - 1) + 1)^2)

Shadowing-masking: the V-cavity G of Torrance-Sparrow / Cook-Torrance,
``min(1, 2 (n.h)(n.v)/(v.h), 2 (n.h)(n.l)/(v.h))``, by default for Beckmann;
Smith's separable G = G1(v) G1(l) by default for GGX (exact) and, on request,
for Beckmann (Walter et al.'s rational approximation of G1); or none (G = 1,
the bound every shadowing-masking term lies under). Fresnel: exact
unpolarised dielectric Fresnel at ``ior``, Schlick's approximation with the
same F0 (``fresnel="schlick"``: F0 + (1 - F0)(1 - cos)^5), or ``fresnel="flat"``
(F constant, the limit F0 -> 1).

These variants are the *family* the lookup tables are built over (see
``nodes/roughness/lut.py``): the tables record how much m, the off-specular
shift and the lobe integral move across it.

Diffuse: Lambert, f_d = rho_d / pi.

:func:`led_responses` evaluates the whole model per pixel and LED (distant
lights): the simulator's renderer and the console's validation rendering both
render maps through it.

Every function is vectorised over numpy arrays (any float dtype); cosines
are clipped so that light below the horizon (n.l <= 0) or a view below it
contributes zero.

References: Torrance & Sparrow, JOSA 1967; Cook & Torrance, ACM TOG 1982;
Walter, Marschner, Li, Torrance, "Microfacet models for refraction through
rough surfaces", EGSR 2007 (GGX, Smith G).
"""

from __future__ import annotations

import numpy as np

DEFAULT_IOR = 1.5


def fresnel_dielectric(cos_d, ior=DEFAULT_IOR):
    """Unpolarised Fresnel reflectance of a dielectric for incidence cosine ``cos_d``."""
    c = np.clip(cos_d, 0.0, 1.0)
    g2 = ior * ior - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return 0.5 * a * a * (1.0 + b * b)


def ior_from_f0(f0):
    """The dielectric index whose normal-incidence reflectance is ``f0``: (1 + sqrt f0) / (1 - sqrt f0).

    How the simulator gives every rho_s its own Fresnel curve (0.04: glass, 1.5; 0.9: metal-like, 38).
    """
    r = np.sqrt(np.clip(f0, 1e-4, 0.998))
    return (1 + r) / (1 - r)


def fresnel_normalised(cos_d, ior=DEFAULT_IOR):
    """F(cos_d) / F(1): 1 at normal incidence, rising towards grazing."""
    return fresnel_dielectric(cos_d, ior) / fresnel_dielectric(1.0, ior)


def beckmann_ndf(cos_h, m):
    c2 = np.clip(cos_h, 1e-6, 1.0) ** 2
    tan2 = (1.0 - c2) / c2
    m2 = np.asarray(m) ** 2
    return np.where(cos_h > 0, np.exp(-tan2 / m2) / (np.pi * m2 * c2 * c2), 0.0)


def beckmann_aniso_ndf(h_t, h_b, h_n, m1, m2):
    hn = np.clip(h_n, 1e-6, None)
    e = ((h_t / m1) ** 2 + (h_b / m2) ** 2) / (hn * hn)
    return np.where(h_n > 0, np.exp(-e) / (np.pi * m1 * m2 * hn ** 4), 0.0)


def ggx_ndf(cos_h, alpha):
    c2 = np.clip(cos_h, 0.0, 1.0) ** 2
    a2 = np.asarray(alpha) ** 2
    d = c2 * (a2 - 1.0) + 1.0
    return np.where(cos_h > 0, a2 / (np.pi * d * d), 0.0)


def g_vcavity(n_h, n_v, n_l, v_h):
    vh = np.clip(v_h, 1e-12, None)
    return np.clip(np.minimum(2 * n_h * n_v / vh, 2 * n_h * n_l / vh), 0.0, 1.0)


def _smith_beckmann_g1(n_x, m):
    """Walter et al. 2007, eq. 27: G1 of Beckmann, a = 1 / (m tan theta), rational in a below 1.6."""
    c = np.clip(n_x, 1e-12, 1.0)
    a = c / (np.asarray(m) * np.sqrt(np.maximum(1.0 - c * c, 1e-24)))
    g = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    return np.where(a < 1.6, g, 1.0)


def g_smith_beckmann(n_v, n_l, m):
    return _smith_beckmann_g1(n_v, m) * _smith_beckmann_g1(n_l, m)


def _smith_ggx_g1(n_x, alpha):
    c2 = np.clip(n_x, 1e-12, 1.0) ** 2
    return 2.0 / (1.0 + np.sqrt(1.0 + np.asarray(alpha) ** 2 * (1.0 - c2) / c2))


def g_smith_ggx(n_v, n_l, alpha):
    return _smith_ggx_g1(n_v, alpha) * _smith_ggx_g1(n_l, alpha)


def fresnel_factor(cos_d, fresnel="dielectric", ior=DEFAULT_IOR):
    """F(cos_d) / F(1) of a Fresnel model: ``dielectric`` (exact), ``schlick`` (same F0) or ``flat`` (1)."""
    if fresnel == "dielectric":
        return fresnel_normalised(cos_d, ior)
    if fresnel == "schlick":
        f0 = fresnel_dielectric(1.0, ior)
        return 1.0 + (1.0 / f0 - 1.0) * (1.0 - np.clip(cos_d, 0.0, 1.0)) ** 5
    if fresnel == "flat":
        return np.ones_like(np.asarray(cos_d, dtype=float))
    raise ValueError(f"unknown Fresnel {fresnel!r} (known: {FRESNEL})")


MODELS = ("beckmann", "ggx")
SHADOWING = ("vcavity", "smith", "none")
FRESNEL = ("dielectric", "schlick", "flat")


def torrance_sparrow_cos(n_l, n_v, n_h, v_h, rough1, rough2=None, h_t=None, h_b=None, *,
                         model="beckmann", ior=DEFAULT_IOR, shadowing=None, fresnel="dielectric"):
    """f_s * (n.l) for rho_s = 1, from the dot products of the geometry.

    ``h_t``, ``h_b`` (half-vector along tangent and bitangent) are needed only
    for anisotropic Beckmann (``rough2`` given). Zero where n.l <= 0 or n.v <= 0.
    ``shadowing`` None: the model's own (V-cavity for Beckmann, Smith for GGX).
    """
    if model == "beckmann":
        if rough2 is None:
            D = beckmann_ndf(n_h, rough1)
        else:
            if h_t is None or h_b is None:
                raise ValueError("anisotropic Beckmann needs the half vector's tangent components")
            D = beckmann_aniso_ndf(h_t, h_b, n_h, rough1, rough2)
    elif model == "ggx":
        if rough2 is not None:
            raise ValueError("anisotropic GGX is not part of the model")
        D = ggx_ndf(n_h, rough1)
    else:
        raise ValueError(f"unknown specular model {model!r} (known: {MODELS})")
    shadowing = shadowing or ("vcavity" if model == "beckmann" else "smith")
    if shadowing == "vcavity":
        G = g_vcavity(n_h, n_v, n_l, v_h)
    elif shadowing == "smith":
        rough = rough1 if rough2 is None else np.sqrt(np.asarray(rough1) * np.asarray(rough2))
        G = (g_smith_beckmann if model == "beckmann" else g_smith_ggx)(n_v, n_l, rough)
    elif shadowing == "none":
        G = 1.0
    else:
        raise ValueError(f"unknown shadowing {shadowing!r} (known: {SHADOWING})")
    F = fresnel_factor(v_h, fresnel, ior)
    out = D * F * G / (4.0 * np.clip(n_v, 1e-6, None))  # f_s * n.l = D F G / (4 n.v)
    return np.where((n_l > 0) & (n_v > 0), out, 0.0)


def specular_cos(l, v, n, rough1, rough2=None, *, tangent=None, model="beckmann", ior=DEFAULT_IOR, shadowing=None,
                 fresnel="dielectric"):
    """Torrance-Sparrow f_s * (n.l) for rho_s = 1 from unit vectors (..., 3) that broadcast.

    ``rough1``/``rough2`` are Beckmann m (or GGX alpha) along the tangent and
    bitangent (``rough2=None``: isotropic).
    """
    h = l + v
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    dot = lambda a, b: np.sum(a * b, axis=-1)  # noqa: E731
    h_t = h_b = None
    if rough2 is not None:
        if tangent is None:
            raise ValueError("anisotropic Beckmann needs a tangent")
        h_t, h_b = dot(h, tangent), dot(h, np.cross(n, tangent))
    return torrance_sparrow_cos(dot(n, l), dot(n, v), dot(n, h), dot(v, h), rough1, rough2, h_t, h_b,
                                model=model, ior=ior, shadowing=shadowing, fresnel=fresnel)


def diffuse_cos(l, n):
    """Lambert f_d * (n.l) for rho_d = 1."""
    return np.clip(np.sum(n * l, axis=-1), 0.0, None) / np.pi


def reflect(v, n):
    """Mirror direction of ``v`` about ``n``: 2 (n.v) n - v."""
    return 2.0 * np.sum(n * v, axis=-1, keepdims=True) * n - v


def led_responses(n, v, t, m1, m2, rho_s, dirs, *, ior=1.5, anisotropic=True, dtype=np.float32):
    """Per-LED diffuse (cos/pi) and specular (rho_s f_s cos) responses of P pixels: two (P, n_dirs) arrays.

    ``dirs`` is (n_dirs, 3), the same for every pixel (distant lights), or (P, n_dirs, 3), per pixel.
    ``ior``: one index, or one per pixel (P, 1).
    """
    n, v, t = (np.asarray(a, dtype=dtype) for a in (n, v, t))
    L = np.asarray(dirs, dtype=dtype)
    dot = (lambda a: a @ L.T) if L.ndim == 2 else (lambda a: np.einsum("pc,pnc->pn", a, L))
    nl = dot(n)
    vl = dot(v)
    nv = np.sum(n * v, -1, keepdims=True)
    inv = 1.0 / np.sqrt(np.maximum(2.0 + 2.0 * vl, 1e-12))
    nh = (nl + nv) * inv
    vh = (vl + 1.0) * inv
    if anisotropic:
        b = np.cross(n, t)
        ht = (dot(t) + np.sum(t * v, -1, keepdims=True)) * inv
        hb = (dot(b) + np.sum(b * v, -1, keepdims=True)) * inv
        spec = torrance_sparrow_cos(nl, nv, nh, vh, m1[:, None].astype(dtype), m2[:, None].astype(dtype), ht, hb,
                                    ior=ior)
    else:
        spec = torrance_sparrow_cos(nl, nv, nh, vh, m1[:, None].astype(dtype), ior=ior)
    spec *= np.asarray(rho_s, dtype=dtype)[:, None]
    diff = np.maximum(nl, 0.0) * dtype(1.0 / np.pi)
    return diff, spec.astype(dtype, copy=False)
