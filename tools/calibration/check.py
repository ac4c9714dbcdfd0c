"""The rig's health at a glance: maps of the fixture against what the fixture is.

The fixture's shape is known exactly (balls of known radius on a board the
maps' diffuse albedo shows), so a session of it, processed like any capture,
measures the rig end to end:

* chrome balls: the specular normal against the sphere's normal (reported
  only: a mirror is below the lighting resolution, see :data:`INFORMATION`);
* the white ball: the diffuse normal against the sphere's (gains: an LED
  brighter than the rig file says pulls the diffuse normal towards it), the
  spread of its diffuse albedo over the ball (gain errors shade it) and of
  its colour (the channel gains: a white ball stays white).

The balls sit up to ~15 cm from the subject centre, and the estimator takes
light directions from the centre (parallax within a subject is a documented
limit), so what is compared is what a perfect rig file would give there, not
the sphere's normal itself: a ray leaving the ball point X along d meets the
LED sphere at P, which the estimator sees along P - centre. For chrome the
expected normal is the half vector of v and that direction for the mirror
ray d = 2 (n.v) n - v; for the white ball, that direction for d = n (its
irradiance-weighted mean direction, to first order).

Each figure has a bound (:data:`BOUNDS`) a healthy rig meets: set from what
the calibrated simulated rig of ``lightstage demo calibration`` gives, with
margin, where the nominal (uncalibrated) one fails.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lightstage.messages.targets import Fixture
from .fixture import CameraGeometry, ball_pixels, locate

BOUNDS = {  # calibrated simulated rig (demo calibration): 0.37-0.47 deg, 0.45 %, 0.25 %; nominal: 1.4-3.0 deg, 3 %
    "white_normal_median_deg": 1.0,
    "white_albedo_spread": 0.015,  # quartile spread / median of the diffuse albedo over the ball
    "white_colour_spread": 0.01,  # largest channel's deviation from the mean channel, relative
}
# Reported, not judged: a mirror is far below the lighting resolution of ~150 LEDs, its specular normals snap
# to LED half vectors by degrees (README, Limits), calibrated or not.
INFORMATION = ("chrome_normal_median_deg", "chrome_normal_p90_deg")


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def seen_from_centre(X: np.ndarray, d: np.ndarray, center, radius: float) -> np.ndarray:
    """Where rays from X (inside the LED sphere) along unit d meet it, as directions from its centre."""
    c = np.asarray(center, dtype=np.float64)
    oc = X - c
    b = np.sum(d * oc, axis=-1)
    t = -b + np.sqrt(np.maximum(b * b - (np.sum(oc * oc, axis=-1) - radius ** 2), 0.0))
    P = X + t[..., None] * d - c
    return P / np.linalg.norm(P, axis=-1, keepdims=True)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def check_camera(maps: dict, sidecar: dict, fixture: Fixture, center=(0.0, 0.0, 0.0), radius: float = 1.0) -> dict:
    """Figures of one camera's maps of the fixture (module docstring)."""
    h, w = maps["valid"].shape
    K = np.asarray(sidecar["intrinsics"], dtype=np.float64).reshape(3, 3)
    pose = np.asarray(sidecar["pose"], dtype=np.float64).reshape(4, 4)
    dist = np.asarray(sidecar.get("geometry", {}).get("distortion", []), dtype=np.float64)
    cam = CameraGeometry(sidecar.get("camera", "camera"), K, pose, dist, (w, h))
    albedo = maps["diffuse_albedo"]
    T, located, _ = locate(albedo, cam, fixture)
    centers = fixture.centers_in(T)
    out: dict = {"camera": cam.name, "board": located}
    errs = []
    spec_n = maps["specular_normal"].reshape(-1, 3)
    has_signal = (np.linalg.norm(spec_n, axis=1) > 0.5) & (maps["specular_albedo"].reshape(-1) > 0)
    for i, s in fixture.of_kind("chrome"):  # a mirror is below the roughness resolution (not "valid"): its
        b = ball_pixels(cam, centers[i], s.radius)  # normal is still measured
        use = has_signal[b.index] & (b.cos_view > np.cos(np.radians(60)))
        n, v = b.n[use], b.v[use]
        mirror = 2 * np.sum(n * v, axis=1, keepdims=True) * n - v
        expected = _unit(v + seen_from_centre(b.X[use], mirror, center, radius))
        errs.append(_angle(spec_n[b.index[use]], expected))
    e = np.concatenate(errs) if errs else np.array([])
    out["chrome_pixels"] = int(e.size)
    out["chrome_normal_median_deg"] = round(float(np.median(e)), 4) if e.size else None
    out["chrome_normal_p90_deg"] = round(float(np.percentile(e, 90)), 4) if e.size else None
    for i, s in fixture.of_kind("diffuse")[:1]:
        b = ball_pixels(cam, centers[i], s.radius)
        a = albedo.reshape(h * w, -1)[b.index].astype(np.float64)
        lit = (a.mean(axis=1) > 0) & (b.cos_view > np.cos(np.radians(60)))
        nd = maps["diffuse_normal"].reshape(-1, 3)[b.index[lit]]
        en = _angle(nd, seen_from_centre(b.X[lit], b.n[lit], center, radius))
        grey = a[lit].mean(axis=1)
        q1, med, q3 = np.percentile(grey, [25, 50, 75]) if grey.size else (np.nan,) * 3
        colour = a[lit].mean(axis=0)
        out["white_pixels"] = int(lit.sum())
        out["white_normal_median_deg"] = round(float(np.median(en)), 4) if en.size else None
        out["white_albedo_spread"] = round(float((q3 - q1) / med), 5) if grey.size else None
        out["white_colour_spread"] = round(float(np.max(np.abs(colour / colour.mean() - 1))), 5) \
            if colour.size > 1 else 0.0
    out["failed"] = [k for k, bound in BOUNDS.items() if out.get(k) is None or out[k] > bound]
    return out


def check_maps(folders: list[Path], rig, fixture: Fixture) -> dict:
    """Every camera's figures, and whether the rig is healthy (every bound met)."""
    from lightstage.nodes.roughness.mapfiles import read_maps

    cams = []
    for f in folders:
        maps, sidecar = read_maps(Path(f))
        res = check_camera(maps, sidecar, fixture, rig.center, rig.radius)
        res["maps"] = str(f)
        res["rig_hash_of_maps"] = (sidecar.get("rig") or {}).get("hash", "")
        cams.append(res)
    stale = [c["camera"] for c in cams if c["rig_hash_of_maps"] and c["rig_hash_of_maps"] != rig.hash]
    return {"check": "fixture", "rig": rig.name, "rig_hash": rig.hash, "bounds": BOUNDS, "cameras": cams,
            "maps_from_another_rig_file": stale, "healthy": all(not c["failed"] for c in cams) and not stale}
