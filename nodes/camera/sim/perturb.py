"""A simulated rig that is not the rig on paper: the truth the calibration tests and demo measure.

:func:`perturbed_rig` takes a nominal rig (``messages.rig.Rig``) and returns
the one the simulator renders with: every LED moved off its nominal place by
a random angle up to ``move_deg`` (and radially by up to ``radial_m``), its
gain scaled by up to +-``gain_spread`` with a colour tint of up to
+-``tint``, ``dead`` LEDs off, each camera's focal length, principal point,
lens distortion and pose off their nominal values, and leaky polarizers.
Everything is drawn from one seed, so a test knows exactly what it should
find.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lightstage.messages.rig import Rig, RigCamera


def _rotate_towards(d: np.ndarray, angle: np.ndarray, rng) -> np.ndarray:
    """Each unit vector turned by its angle about a random perpendicular axis."""
    r = rng.normal(size=d.shape)
    r -= np.sum(r * d, axis=1, keepdims=True) * d
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    return np.cos(angle)[:, None] * d + np.sin(angle)[:, None] * r


def perturb_camera(cam: RigCamera, rng, *, focal=0.03, principal_px=8.0, k1=(-0.15, -0.05), k2=0.05,
                   tangential=5e-4, rotation_deg=1.0, offset_m=0.005, specular_leak=(0.002, 0.02),
                   diffuse_leak=(0.005, 0.03)) -> RigCamera:
    fx, fy, cx, cy = cam.intrinsics
    f = 1 + rng.uniform(-focal, focal)
    intr = (fx * f, fy * f * (1 + rng.uniform(-0.002, 0.002)), cx + rng.uniform(-principal_px, principal_px),
            cy + rng.uniform(-principal_px, principal_px))
    dist = (rng.uniform(*k1), rng.uniform(-k2, k2), rng.uniform(-tangential, tangential),
            rng.uniform(-tangential, tangential), 0.0)
    P = cam.pose_matrix.copy()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(rng.uniform(0.3, 1.0) * rotation_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    P[:3, :3] = R @ P[:3, :3]
    P[:3, 3] += rng.uniform(-offset_m, offset_m, 3)
    return replace(cam, intrinsics=intr, distortion=dist, pose=tuple(P.ravel()),
                   specular_leak=float(rng.uniform(*specular_leak)), diffuse_leak=float(rng.uniform(*diffuse_leak)))


def perturbed_rig(nominal: Rig, *, seed: int = 0, move_deg: float = 3.0, radial_m: float = 0.01,
                  gain_spread: float = 0.3, tint: float = 0.05, dead: int = 2, cameras: bool = True) -> Rig:
    """The simulated truth of ``nominal`` (module docstring)."""
    rng = np.random.default_rng(seed)
    if nominal.positions is None:
        raise ValueError("perturbing needs LED positions (a rig with positions)")
    c = np.asarray(nominal.center)
    rel = nominal.positions - c
    dist = np.linalg.norm(rel, axis=1)
    dirs = _rotate_towards(rel / dist[:, None], np.radians(rng.uniform(0.0, move_deg, len(dist))), rng)
    positions = c + dirs * (dist + rng.uniform(-radial_m, radial_m, len(dist)))[:, None]
    mono = 1 + rng.uniform(-gain_spread, gain_spread, len(dist))
    colour = 1 + rng.uniform(-tint, tint, (len(dist), 3))
    gains = mono[:, None] * colour
    present = nominal.present.copy()
    if dead:
        present[rng.choice(np.flatnonzero(present), size=dead, replace=False)] = False
    gains[~present] = 1.0  # unused (dark), but the file wants positive numbers
    rig = nominal.with_lights(positions=positions, channel_gains=gains, present=present)
    if cameras:
        rig = replace(rig, cameras={n: perturb_camera(cam, rng) for n, cam in nominal.cameras.items()})
    return replace(rig, name=nominal.name + "-truth", calibrations={})
