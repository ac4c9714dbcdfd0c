"""Render a scene under LED patterns, then split by polarization and expose a sensor.

Units: a pattern's *emission* (see :mod:`messages.patterns`) is in steradians
of unit radiance, so a white Lambertian surface under ``full`` has radiance
~1 (exactly 1 for a continuous sphere). A pixel's radiance under emission E is

    I = sum_k R(w_k) E_k,   R = rho_d / pi (n.l)+ + rho_s f_s (n.l)+

The per-LED response R is computed tile by tile (pixels x LEDs, from matrix
products of the geometry), and every pattern of the program then comes from
one matrix product with the emission matrix.

LEDs are points by default; ``led_radius_deg`` > 0 makes them discs sampled
at 7 directions (centre and a hexagon at 0.7 of the radius).

Lights are distant by default (the same direction from every surface point).
A :class:`Lights` with positions puts them where a real stage has them: the
direction from each surface point X is normalize(P_k - X) and the emission,
defined at the subject centre c, falls off as |P_k - c|^2 / |P_k - X|^2
(parallax, the thing a calibrated rig corrects). A Lights may also give each
LED's gain per colour channel (the diffuse then takes the LED's colour).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightstage.messages.brdf import ior_from_f0, led_responses
from lightstage.messages.layouts import Layout
from .scenes import Scene


def _disc_directions(dirs: np.ndarray, radius_deg: float) -> np.ndarray:
    """(n, s, 3) sample directions across each LED's disc."""
    if radius_deg <= 0:
        return dirs[:, None, :]
    a = np.radians(radius_deg) * 0.7
    ref = np.where(np.abs(dirs[:, [1]]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(dirs, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(dirs, e1)
    out = [dirs]
    for k in range(6):
        phi = k * np.pi / 3
        d = np.cos(a) * dirs + np.sin(a) * (np.cos(phi) * e1 + np.sin(phi) * e2)
        out.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.stack(out, axis=1)


def scene_ior(scene: Scene):
    """The Fresnel index per pixel (flat array) or the scene's one number (see ``Scene.ior``)."""
    if scene.ior is not None:
        return float(scene.ior)
    return ior_from_f0(scene.specular_albedo.ravel()).astype(np.float32)


def _pick(ior, sel):
    return ior if np.isscalar(ior) else ior[sel][:, None]


@dataclass(frozen=True)
class Lights:
    """Where the LEDs really are and what colour they are (the simulated truth of a rig).

    ``positions`` (n, 3) metres with ``center`` the subject centre the emission is
    defined at; None: distant lights along the layout's directions.
    ``channel_gains`` (n, 3): each LED's output per colour channel relative to its
    mono gain (the diffuse takes it; the specular, mono, takes the mean).
    """

    positions: np.ndarray | None = None
    center: tuple = (0.0, 0.0, 0.0)
    channel_gains: np.ndarray | None = None


def _sample_positions(positions: np.ndarray, center, radius_deg: float) -> np.ndarray:
    """(n, s, 3) points across each LED's disc (of angular radius ``radius_deg`` seen from the centre)."""
    c = np.asarray(center, dtype=np.float64)
    vec = positions - c
    dist = np.linalg.norm(vec, axis=1, keepdims=True)
    dirs = _disc_directions(vec / dist, radius_deg)  # (n, s, 3)
    # a point of the disc's plane through P_k along each sample direction
    cosang = np.einsum("nsc,nc->ns", dirs, vec / dist)
    return c + dirs * (dist[:, None, :] / cosang[..., None])  # (n, 1, 1) / (n, s, 1)


def render_emissions(scene: Scene, layout: Layout, emission: np.ndarray, *, led_radius_deg: float = 0.0,
                     tile_px: int = 4096, lights: Lights | None = None,
                     progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse (n_e, h, w, 3) and specular (n_e, h, w) radiance under each row of ``emission`` (n_e, n_leds).

    Only LEDs lit in some row are evaluated (an OLAT row costs one LED). ``tile_px``: pixels per tile where the
    lights are directions; with positions (``lights``), tiles hold ~150 000 pixel-LED samples instead.
    ``progress("render", pixels_done, pixels)``, if given, is called every few tiles.
    """
    emission = np.atleast_2d(np.asarray(emission, dtype=np.float64))
    if emission.shape[1] != layout.n:
        raise ValueError(f"emission has {emission.shape[1]} LEDs, layout {layout.n}")
    lights = lights or Lights()
    lit = np.flatnonzero(np.any(emission != 0, axis=0))
    h, w = scene.mask.shape
    idx = np.flatnonzero(scene.mask.ravel())
    n_e = emission.shape[0]
    D = np.zeros((n_e, h * w, 3), np.float32)
    S = np.zeros((n_e, h * w), np.float32)
    if lit.size == 0:
        return D.reshape(n_e, h, w, 3), S.reshape(n_e, h, w)
    gains_c = np.ones((layout.n, 3)) if lights.channel_gains is None else np.asarray(lights.channel_gains, float)
    gains_c = gains_c[lit] / gains_c[lit].mean(axis=1, keepdims=True)
    if lights.positions is None:
        samples = _disc_directions(layout.directions[lit], led_radius_deg)  # (n, s, 3)
        points = None
    else:
        points = _sample_positions(np.asarray(lights.positions, float)[lit], lights.center, led_radius_deg)
        samples = None
        c = np.asarray(lights.center, dtype=np.float64)
        dist2_c = np.sum((points - c) ** 2, axis=-1).reshape(-1)  # (n*s,)
        pts = points.reshape(-1, 3)
        pts2 = np.einsum("nc,nc->n", pts, pts)
        # tiles of ~150 000 pixel-LED samples, cache-sized whatever the LED count (an OLAT render's were 4096
        # pixels of one LED: its time went to the tiles' overhead)
        tile_px = max(64, 150_000 // max(points.shape[0] * points.shape[1], 1))
    n_s = (samples if samples is not None else points).shape[1]
    E = (np.repeat(emission[:, lit], n_s, axis=1) / n_s).T.astype(np.float32)  # (n*s, n_e)
    # coloured LEDs: the three channels' emissions side by side, [(n*s), channel * n_e + e], one product for all
    Ec = np.concatenate([(np.repeat(emission[:, lit] * gains_c[:, ch][None, :], n_s, axis=1) / n_s).T
                         for ch in range(3)], axis=1).astype(np.float32) if lights.channel_gains is not None else None
    normal = scene.normal.reshape(-1, 3)
    view = scene.view.reshape(-1, 3)
    tangent = scene.tangent.reshape(-1, 3)
    position = scene.position.reshape(-1, 3)
    m1, m2 = scene.m1.ravel(), scene.m2.ravel()
    rho_s, rho_d = scene.specular_albedo.ravel(), scene.diffuse_albedo.reshape(-1, 3)
    ior = scene_ior(scene)
    aniso = bool(np.any(scene.anisotropic))
    for n_tile, start in enumerate(range(0, len(idx), tile_px)):
        if progress is not None and n_tile % 16 == 0:
            progress("render", start, len(idx))
        sel = idx[start:start + tile_px]
        if sel[-1] - sel[0] + 1 == len(sel):  # a run of the mask: views instead of copies
            sel = slice(int(sel[0]), int(sel[-1]) + 1)
        if points is None:
            dirs, falloff = samples.reshape(-1, 3), None
        else:
            # |P - X|^2 and n.(P - X) from matrix products: the (p, n*s, 3) vectors P - X are made only for the
            # shiny pixels, which need the whole direction (v.l, t.l)
            X = position[sel]
            d2 = np.einsum("pc,pc->p", X, X)[:, None] - 2.0 * (X @ pts.T) + pts2[None, :]
            inv_d = 1.0 / np.sqrt(d2)
            falloff = (dist2_c[None, :] / d2).astype(np.float32)
        shiny = rho_s[sel] > 0  # a matte pixel (a printed board, a white ball) needs no specular term
        if points is not None and shiny.any():
            pick = slice(None) if shiny.all() else shiny
            dirs = ((pts[None, :, :] - X[pick][:, None, :]) * inv_d[pick][..., None]).astype(np.float32)
        if shiny.all():
            diff, spec = led_responses(normal[sel], view[sel], tangent[sel], m1[sel], m2[sel], rho_s[sel], dirs,
                                       ior=_pick(ior, sel), anisotropic=aniso)
        else:
            if points is None:
                diff = normal[sel].astype(np.float32) @ dirs.T
            else:
                nL = normal[sel]
                diff = ((nL @ pts.T - np.einsum("pc,pc->p", nL, X)[:, None]) * inv_d).astype(np.float32)
            np.maximum(diff, 0.0, out=diff)
            diff *= np.float32(1.0 / np.pi)
            spec = np.zeros_like(diff)
            if shiny.any():
                sh = sel[shiny] if isinstance(sel, np.ndarray) else np.flatnonzero(shiny) + sel.start
                _, spec[shiny] = led_responses(normal[sh], view[sh], tangent[sh], m1[sh], m2[sh], rho_s[sh], dirs,
                                               ior=_pick(ior, sh), anisotropic=aniso)
        if falloff is not None:
            diff *= falloff
            spec *= falloff
        S[:, sel] = (spec @ E).T
        rd = rho_d[sel].astype(np.float32)
        if lights.channel_gains is None:  # white LEDs: one product serves every channel
            D[:, sel, :] = (diff @ E).T[:, :, None] * rd[None, :, :]
        else:
            D[:, sel, :] = ((diff @ Ec).reshape(-1, 3, n_e) * rd[:, :, None]).transpose(2, 0, 1)
    if progress is not None:
        progress("render", len(idx), len(idx))
    return D.reshape(n_e, h, w, 3), S.reshape(n_e, h, w)


def render_patterns(scene: Scene, layout: Layout, program, **kw) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse and specular radiance under every pattern of a compiled program."""
    return render_emissions(scene, layout, program.emission, **kw)


def render_olat(scene: Scene, layout: Layout, led: int, emission: float | None = None, **kw):
    """Diffuse and specular radiance with only LED ``led`` lit (default: its solid angle, in sr)."""
    e = np.zeros((1, layout.n))
    e[0, led] = layout.weights[led] if emission is None else emission
    D, S = render_emissions(scene, layout, e, **kw)
    return D[0], S[0]


def combine_polarization(diffuse, specular, polarization: str, *, specular_leak: float = 0.0,
                         diffuse_leak: float = 0.0) -> np.ndarray:
    """Radiance seen through the camera's polarizer (h, w, 3).

    cross    = D/2 + specular_leak * S        (finite extinction lets a little S through)
    parallel = D/2 + diffuse_leak * D + S     (diffuse that kept some polarization)
    so that parallel - cross = (1 - specular_leak) S + diffuse_leak D.
    """
    S = specular[..., None] if specular.ndim == diffuse.ndim - 1 else specular
    if polarization == "cross":
        return 0.5 * diffuse + specular_leak * S
    if polarization == "parallel":
        return (0.5 + diffuse_leak) * diffuse + S
    raise ValueError(f"polarization must be 'cross' or 'parallel', got {polarization!r}")


def expose(radiance, *, exposure_s: float, gain: float = 1.0, radiance_scale: float, black_level: float = 0.0,
           bit_depth: int = 16, e_per_dn: float = 0.0, read_noise_dn: float = 0.0, rng=None,
           relative_noise: float = 0.0, float_output: bool = False) -> np.ndarray:
    """The sensor: radiance -> DN with shot, read and optional relative noise, quantisation, clipping.

    ``radiance_scale`` is DN per second at gain 1 per unit radiance;
    ``e_per_dn`` the conversion gain at gain 1 (0: no shot noise);
    ``relative_noise`` adds Gaussian noise of that fraction of the signal
    (the "1 % image noise" of the accuracy tests). ``float_output`` skips
    quantisation and clipping (an ideal sensor for noise-free tests).
    """
    signal = np.asarray(radiance, dtype=np.float64) * (radiance_scale * exposure_s * gain)
    noisy = signal
    if rng is not None:
        if e_per_dn > 0:
            electrons = np.maximum(signal, 0) * (e_per_dn / gain)
            noisy = noisy + rng.standard_normal(signal.shape) * np.sqrt(electrons) * (gain / e_per_dn)
        if read_noise_dn > 0:
            noisy = noisy + rng.standard_normal(signal.shape) * read_noise_dn
        if relative_noise > 0:
            noisy = noisy + rng.standard_normal(signal.shape) * signal * relative_noise
    dn = noisy + black_level
    if float_output:
        return dn.astype(np.float32)
    top = (1 << bit_depth) - 1
    return np.clip(np.rint(dn), 0, top).astype(np.uint8 if bit_depth <= 8 else np.uint16)
