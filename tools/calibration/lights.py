"""LED directions and positions from chrome balls photographed one light at a time.

For each LED k and each chrome ball a camera sees:

1. the highlight: the pixels of the ball whose normal lies within
   :data:`WINDOW_DEG` of the brightest one's;
2. its centre in *normal space*: h = normalize(sum_p I_p Omega_p n_p), the
   photograph's intensity times the solid angle of normals each pixel covers
   (a glossy ball's highlight is a lobe symmetric about the half vector in
   normal space, not in the image, whose mapping compresses towards the limb);
3. the reflected ray: from X = c + r h along l = 2 (h.v) h - v (v: to the
   camera).

An LED's rays from two balls (or several cameras) meet at its position:
the point closest to all of them in least squares. With one ray only, the
LED is put where the ray meets the rig's sphere (``radius`` about the rig
centre). Directions are then taken from the subject centre.

Not measured (kept as nominal, reported): LEDs whose highlight would lie
beyond :data:`MAX_VIEW_DEG` of a ball's view direction (behind the ball, at
its limb), and LEDs that light no ball (dead: the gains calibration
confirms). An LED measured more than :data:`SWAP_DEG` from its nominal
direction, nearer another LED's, is reported as possibly miswired.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from messages.patterns import olat_pattern
from .fixture import BallPixels, CameraGeometry, ball_pixels
from .frames import CalibrationError

WINDOW_DEG = 4.0  # normals within this of the peak pixel's count (the lobe of a ball with m ~ 0.02 is ~1 deg)
MAX_VIEW_DEG = 65.0  # a highlight beyond this angle between normal and view is squeezed at the limb: not used
DARK_FRACTION = 0.05  # a peak below this fraction of the median LED's: nothing lit the ball
SWAP_DEG = 8.0


@dataclass
class Highlight:
    normal: np.ndarray  # h
    point: np.ndarray  # X
    direction: np.ndarray  # l, towards the LED
    peak: float
    pixels: int
    view_deg: float


def highlight(image: np.ndarray, ball: BallPixels) -> Highlight | None:
    """The highlight of one ball in one OLAT photograph (mono linear image); None if the ball is dark."""
    flat = image.reshape(-1) if image.ndim == 2 else image.mean(axis=-1).reshape(-1)
    I = flat[ball.index].astype(np.float64)
    if I.size == 0:
        return None
    k = int(np.argmax(I))
    peak = float(I[k])
    if not peak > 0:
        return None
    near = ball.n @ ball.n[k] > np.cos(np.radians(WINDOW_DEG))
    w = np.maximum(I[near], 0.0) * ball.omega[near]
    h = np.sum(w[:, None] * ball.n[near], axis=0)
    h /= np.linalg.norm(h)
    v = np.sum(w[:, None] * ball.v[near], axis=0)
    v /= np.linalg.norm(v)
    X = ball.center + ball.radius * h
    l_dir = 2 * (h @ v) * h - v
    return Highlight(h, X, l_dir / np.linalg.norm(l_dir), peak, int(near.sum()),
                     float(np.degrees(np.arccos(np.clip(h @ v, -1, 1)))))


def closest_point(points: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float]:
    """The point nearest to rays (points, unit dirs) in least squares, and the RMS distance to them."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, d in zip(points, dirs):
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ p
    P = np.linalg.solve(A, b)
    miss = [np.linalg.norm((np.eye(3) - np.outer(d, d)) @ (P - p)) for p, d in zip(points, dirs)]
    return P, float(np.sqrt(np.mean(np.square(miss))))


def on_sphere(point: np.ndarray, direction: np.ndarray, center, radius: float) -> np.ndarray:
    """Where the ray leaves the sphere (rig centre, radius) it starts inside."""
    oc = point - np.asarray(center, dtype=np.float64)
    b = direction @ oc
    t = -b + np.sqrt(max(b * b - (oc @ oc - radius ** 2), 0.0))
    return point + t * direction


@dataclass
class LightsResult:
    positions: np.ndarray  # (n, 3): measured, or nominal where not measured
    directions: np.ndarray  # (n, 3) from the subject centre
    measured: np.ndarray  # (n,) bool
    rays: np.ndarray  # (n,) how many rays placed each LED
    dark: np.ndarray  # (n,) bool: lit no ball at all
    miss_mm: np.ndarray  # (n,) RMS distance of the LED's rays to its position (nan: one ray)
    moved_deg: np.ndarray  # (n,) angle from the nominal direction
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        m = self.measured
        return {"lights": int(len(m)), "measured": int(m.sum()), "dark": np.flatnonzero(self.dark).tolist(),
                "unmeasured": np.flatnonzero(~m & ~self.dark).tolist(),
                "from_two_or_more_rays": int(np.sum(self.rays >= 2)),
                "median_ray_miss_mm": _round(np.nanmedian(self.miss_mm[m]) * 1 if m.any() else float("nan")),
                "median_moved_deg": _round(np.median(self.moved_deg[m])) if m.any() else None,
                "max_moved_deg": _round(np.max(self.moved_deg[m])) if m.any() else None, "notes": self.notes}


def _round(x, nd=4):
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def solve_lights(images: dict[str, dict[int, np.ndarray]], cams: dict[str, CameraGeometry],
                 balls: list[tuple[np.ndarray, float]], nominal_positions: np.ndarray, *, rig_center,
                 rig_radius: float, subject_center) -> LightsResult:
    """Measured LED positions and directions (module docstring).

    ``images``: camera -> LED index -> mono linear photograph with that LED alone lit (parallel
    polarization: the chrome balls' specular). ``balls``: (world centre, radius) of each chrome ball.
    """
    n = len(nominal_positions)
    pixels = {(c, i): ball_pixels(cams[c], ctr, rad) for c in images for i, (ctr, rad) in enumerate(balls)}
    found: dict[int, list[Highlight]] = {k: [] for k in range(n)}
    peaks = np.zeros(n)
    for c, per_led in images.items():
        for k, img in per_led.items():
            for i in range(len(balls)):
                hl = highlight(img, pixels[(c, i)])
                if hl is None:
                    continue
                peaks[k] = max(peaks[k], hl.peak)
                if hl.view_deg <= MAX_VIEW_DEG:
                    found[k].append(hl)
    seen = [k for k in range(n) if any(k in per for per in images.values())]
    if not seen:
        raise CalibrationError("no OLAT photograph (patterns led:K) in the session")
    lit_level = np.median(peaks[seen][peaks[seen] > 0]) if np.any(peaks[seen] > 0) else 0.0
    dark = np.zeros(n, bool)
    dark[seen] = peaks[seen] < DARK_FRACTION * lit_level
    positions = np.asarray(nominal_positions, dtype=np.float64).copy()
    measured = np.zeros(n, bool)
    rays = np.zeros(n, int)
    miss = np.full(n, np.nan)
    for k in seen:
        hls = found[k] if not dark[k] else []
        if not hls:
            continue
        pts = np.array([h.point for h in hls])
        dirs = np.array([h.direction for h in hls])
        if len(hls) >= 2 and np.linalg.norm(np.cross(dirs[0], dirs[1:]), axis=1).max() > np.sin(np.radians(2.0)):
            positions[k], m = closest_point(pts, dirs)
            miss[k] = m * 1e3
        else:  # one ray (or nearly parallel ones): where it meets the rig's sphere
            d = dirs.mean(axis=0)
            positions[k] = on_sphere(pts.mean(axis=0), d / np.linalg.norm(d), rig_center, rig_radius)
        measured[k] = True
        rays[k] = len(hls)
    sc = np.asarray(subject_center, dtype=np.float64)
    directions = positions - sc
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    nominal_dirs = nominal_positions - sc
    nominal_dirs = nominal_dirs / np.linalg.norm(nominal_dirs, axis=1, keepdims=True)
    moved = np.degrees(np.arccos(np.clip(np.sum(directions * nominal_dirs, axis=1), -1, 1)))
    notes = []
    for k in np.flatnonzero(measured & (moved > SWAP_DEG)):
        j = int(np.argmax(nominal_dirs @ directions[k]))
        if j != k:
            notes.append(f"LED {k} was found {moved[k]:.1f} deg from its nominal place, where LED {j} should be: "
                         f"are channels {k} and {j} swapped?")
    return LightsResult(positions, directions, measured, rays, dark, miss, moved, notes)


def olat_images(shots, polarization: str) -> dict[int, np.ndarray]:
    """LED index -> mono image of one camera's OLAT photographs in ``polarization``."""
    out = {}
    for (pattern, pol), img in shots.images.items():
        if pol == polarization and pattern.startswith("led:"):
            k = int(pattern[4:])
            out[k] = img.mean(axis=-1) if img.ndim == 3 else img
    return out


__all__ = ["solve_lights", "highlight", "closest_point", "olat_images", "olat_pattern", "LightsResult"]
