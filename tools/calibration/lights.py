"""LED directions and positions from chrome balls photographed one light at a time.

For each LED k and each chrome ball a camera sees:

1. the highlight: its sub-pixel centre in the image, the intensity centroid
   of the ball's pixels within :data:`WINDOW_PX` of the brightest one (the
   lobe of a chrome ball is a few pixels wide: its centroid is the
   specular point's projection to within a few hundredths of a pixel, where
   a centroid taken in normal space is not: the pixel-to-normal mapping
   stretches towards the limb);
2. the specular point X: that pixel's ray (through the calibrated lens)
   meets the ball, with normal h = (X - c) / r;
3. the reflected ray: from X along l = 2 (h.v) h - v (v: to the camera).

The balls' centres come from the fixture's board (:func:`fixture.locate`),
whose pose a single camera knows to ~0.5 mm: enough to turn every
reflected ray by ~1 deg. So the pose is refined with the LEDs
(:func:`refine`): a bundle adjustment of the fixture's pose and every LED
position on the reprojection error, in pixels, of every highlight (the
specular point of P_k on each ball, projected) and every board corner.
Two balls see each LED from two places, which pins both.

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

from lightstage.messages.colour import channel_mean
from lightstage.messages.geometry import rays_at
from lightstage.messages.patterns import olat_pattern
from .fixture import BallPixels, CameraGeometry, ball_pixels
from .frames import CalibrationError

WINDOW_PX = 4  # half-size of the centroid window (a chrome ball's lobe: ~1-2 px; an LED's disc adds its size)
MAX_VIEW_DEG = 65.0  # a highlight beyond this angle between normal and view is squeezed at the limb: not used
DARK_FRACTION = 0.05  # a peak below this fraction of the median LED's: nothing lit the ball
SWAP_DEG = 8.0


@dataclass
class Highlight:
    uv: np.ndarray  # (2,) sub-pixel centre in the image
    normal: np.ndarray  # h
    point: np.ndarray  # X
    direction: np.ndarray  # l, towards the LED
    peak: float
    pixels: int
    view_deg: float


def highlight(image: np.ndarray, ball: BallPixels, cam: CameraGeometry) -> Highlight | None:
    """The highlight of one ball in one OLAT photograph (mono linear image); None if the ball is dark."""
    h, w = image.shape[:2]
    grey = image if image.ndim == 2 else channel_mean(image)
    I = grey.reshape(-1)[ball.index].astype(np.float64)
    if I.size == 0:
        return None
    k = int(np.argmax(I))
    peak = float(I[k])
    if not peak > 0:
        return None
    row, col = divmod(int(ball.index[k]), w)
    r0, r1 = max(row - WINDOW_PX, 0), min(row + WINDOW_PX + 1, h)
    c0, c1 = max(col - WINDOW_PX, 0), min(col + WINDOW_PX + 1, w)
    rows, cols = np.mgrid[r0:r1, c0:c1]
    flat = rows * w + cols
    pos = np.minimum(np.searchsorted(ball.index, flat), len(ball.index) - 1)  # ball.index is sorted
    on_ball = ball.index[pos] == flat
    win = np.where(on_ball, grey[r0:r1, c0:c1], 0.0).astype(np.float64)
    win = np.maximum(win - 0.01 * peak, 0.0)  # what is not the lobe (leak, noise) left out
    total = win.sum()
    uv = np.array([[np.sum(win * (cols + 0.5)) / total, np.sum(win * (rows + 0.5)) / total]])
    ray = rays_at(cam.K, cam.pose, uv, cam.distortion)[0]
    o = cam.pose[:3, 3]
    oc = o - ball.center
    b = ray @ oc
    disc = b * b - (oc @ oc - ball.radius ** 2)
    if disc <= 0:
        return None  # the centroid fell off the limb
    X = o + ray * (-b - np.sqrt(disc))
    n = (X - ball.center) / ball.radius
    v = -ray
    l_dir = 2 * (n @ v) * n - v
    return Highlight(uv[0], n, X, l_dir / np.linalg.norm(l_dir), peak, int(np.count_nonzero(win)),
                     float(np.degrees(np.arccos(np.clip(n @ v, -1, 1)))))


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
    residual_px: np.ndarray  # (n,) RMS reprojection residual of the LED's highlights after refinement
    moved_deg: np.ndarray  # (n,) angle from the nominal direction
    notes: list[str] = field(default_factory=list)
    world_from_board: np.ndarray | None = None  # the fixture's refined pose
    fixture_shift_mm: float = 0.0  # how far refinement moved it from where its board put it

    def summary(self) -> dict:
        m = self.measured
        return {"lights": int(len(m)), "measured": int(m.sum()), "dark": np.flatnonzero(self.dark).tolist(),
                "unmeasured": np.flatnonzero(~m & ~self.dark).tolist(),
                "from_two_or_more_rays": int(np.sum(self.rays >= 2)),
                "median_residual_px": _round(np.nanmedian(self.residual_px[m]) if m.any() else float("nan")),
                "max_residual_px": _round(np.nanmax(self.residual_px[m]) if m.any() else float("nan")),
                "fixture_shift_mm": _round(self.fixture_shift_mm, 3),
                "median_moved_deg": _round(np.median(self.moved_deg[m])) if m.any() else None,
                "max_moved_deg": _round(np.max(self.moved_deg[m])) if m.any() else None, "notes": self.notes}


def _round(x, nd=4):
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def specular_points(P: np.ndarray, c: np.ndarray, r: float, o: np.ndarray, iterations: int = 40) -> np.ndarray:
    """Points X (m, 3) on balls (centres ``c``, radius ``r``) that mirror LEDs at ``P`` into a camera at ``o``:
    the normal bisects the directions to the LED and to the camera (fixed-point iteration; the ball is small
    against both distances, so it contracts fast)."""
    n = _unit(_unit(P - c) + _unit(o - c))
    for _ in range(iterations):
        X = c + r * n
        n = _unit(_unit(P - X) + _unit(o - X))
    return c + r * n


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def refine(observations: list[tuple[str, int, int, np.ndarray]], cams: dict[str, CameraGeometry], fixture,
           world_from_board: np.ndarray, corners: dict, positions: dict[int, np.ndarray], *, rig_center,
           rig_radius: float, radius_prior_m: float = 0.05):
    """Bundle adjustment of the fixture pose and the LED positions (module docstring).

    ``observations``: (camera, ball index into the fixture's spheres, LED, highlight uv);
    ``corners``: camera -> Detection of the fixture's board; ``positions``: LED -> starting position.
    A weak prior keeps LEDs seen by one ray on the rig's sphere (their distance is otherwise free).
    Returns (world-from-board, {LED: position}, {LED: RMS highlight residual in pixels}).
    """
    from scipy.optimize import least_squares
    from lightstage.messages.geometry import project_points
    from .cameras import _matrix

    leds = sorted(positions)
    slot = {k: i for i, k in enumerate(leds)}
    radius = {i: fixture.spheres[i].radius for _, i, _, _ in observations}
    board_pts = fixture.board.corners
    ball_in_board = np.array([s.center for s in fixture.spheres])
    by_cam: dict[str, list] = {}
    for cam, ball, led, uv in observations:
        by_cam.setdefault(cam, []).append((ball, slot[led], uv))
    packed = {cam: (np.array([b for b, _, _ in obs]), np.array([j for _, j, _ in obs]),
                    np.array([uv for _, _, uv in obs]), np.array([radius[b] for b, _, _ in obs]))
              for cam, obs in by_cam.items()}
    ctr = np.asarray(rig_center, dtype=np.float64)

    def unpack(x):
        T = world_from_board @ _matrix(x[:3], x[3:6])
        return T, x[6:].reshape(-1, 3)

    def residual(x):
        T, P = unpack(x)
        out = []
        for cam, (balls, js, uv, rad) in packed.items():
            g = cams[cam]
            c = ball_in_board[balls] @ T[:3, :3].T + T[:3, 3]
            X = specular_points(P[js], c, rad[:, None], g.pose[:3, 3])
            out.append((project_points(g.K, g.pose, X, g.distortion) - uv).ravel())
        for cam, det in corners.items():
            g = cams[cam]
            pts = board_pts[det.ids] @ T[:3, :3].T + T[:3, 3]
            out.append((project_points(g.K, g.pose, pts, g.distortion) - 0.5 - det.points).ravel())
        out.append((np.linalg.norm(P - ctr, axis=1) - rig_radius) * (0.1 / radius_prior_m))  # 0.1 px per sigma
        return np.concatenate(out)

    x0 = np.concatenate([np.zeros(6), np.array([positions[k] for k in leds]).ravel()])
    n_res = len(residual(x0))
    sparsity = np.zeros((n_res, len(x0)), bool)
    sparsity[:, :6] = True
    row = 0
    for cam, (balls, js, uv, rad) in packed.items():
        for j in js:
            sparsity[row:row + 2, 6 + 3 * j:9 + 3 * j] = True
            row += 2
    row += sum(2 * len(det.ids) for det in corners.values())
    for j in range(len(leds)):
        sparsity[row + j, 6 + 3 * j:9 + 3 * j] = True
    sol = least_squares(residual, x0, jac_sparsity=sparsity, loss="soft_l1", f_scale=0.3, x_scale="jac",
                        xtol=1e-12, ftol=1e-12, max_nfev=200)
    T, P = unpack(sol.x)
    res = residual(sol.x)
    per_led: dict[int, list] = {}
    row = 0
    for cam, (balls, js, uv, rad) in packed.items():
        for j in js:
            per_led.setdefault(leds[j], []).append(res[row:row + 2])
            row += 2
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in per_led.items()}
    return T, {k: P[slot[k]] for k in leds}, rms


def solve_lights(images: dict[str, dict[int, np.ndarray]], cams: dict[str, CameraGeometry], fixture,
                 world_from_board: np.ndarray, nominal_positions: np.ndarray, *, rig_center, rig_radius: float,
                 subject_center, corners: dict | None = None) -> LightsResult:
    """Measured LED positions and directions (module docstring).

    ``images``: camera -> LED index -> mono linear photograph with that LED alone lit (parallel
    polarization: the chrome balls' specular). ``fixture`` at ``world_from_board`` (located from its board,
    whose detections ``corners``, camera -> Detection, take part in the refinement).
    """
    n = len(nominal_positions)
    chrome = [i for i, _ in fixture.of_kind("chrome")]
    centers = fixture.centers_in(world_from_board)
    pixels = {(c, i): ball_pixels(cams[c], centers[i], fixture.spheres[i].radius) for c in images for i in chrome}
    found: dict[int, list[tuple[str, int, Highlight]]] = {k: [] for k in range(n)}
    peaks = np.zeros(n)
    for c, per_led in images.items():
        for k, img in per_led.items():
            for i in chrome:
                hl = highlight(img, pixels[(c, i)], cams[c])
                if hl is None:
                    continue
                peaks[k] = max(peaks[k], hl.peak)
                if hl.view_deg <= MAX_VIEW_DEG:
                    found[k].append((c, i, hl))
    seen = [k for k in range(n) if any(k in per for per in images.values())]
    if not seen:
        raise CalibrationError("no OLAT photograph (patterns led:K) in the session")
    lit_level = np.median(peaks[seen][peaks[seen] > 0]) if np.any(peaks[seen] > 0) else 0.0
    dark = np.zeros(n, bool)
    dark[seen] = peaks[seen] < DARK_FRACTION * lit_level
    for k in seen:  # a ball the LED does not light shows only leak and noise there: not a highlight
        found[k] = [f for f in found[k] if f[2].peak >= DARK_FRACTION * lit_level]
    positions = np.asarray(nominal_positions, dtype=np.float64).copy()
    measured = np.zeros(n, bool)
    rays = np.zeros(n, int)
    miss = np.full(n, np.nan)  # RMS highlight residual (px) after refinement
    for k in seen:
        hls = [f[2] for f in found[k]] if not dark[k] else []
        if not hls:
            continue
        pts = np.array([h.point for h in hls])
        dirs = np.array([h.direction for h in hls])
        if len(hls) >= 2 and np.linalg.norm(np.cross(dirs[0], dirs[1:]), axis=1).max() > np.sin(np.radians(2.0)):
            positions[k], _ = closest_point(pts, dirs)
        else:  # one ray (or nearly parallel ones): where it meets the rig's sphere
            d = dirs.mean(axis=0)
            positions[k] = on_sphere(pts.mean(axis=0), d / np.linalg.norm(d), rig_center, rig_radius)
        measured[k] = True
        rays[k] = len(hls)
    shift_mm = 0.0
    if measured.any():
        obs = [(c, i, k, h.uv) for k in np.flatnonzero(measured) for c, i, h in found[k]]
        T, refined, rms = refine(obs, cams, fixture, world_from_board, corners or {},
                                 {int(k): positions[k] for k in np.flatnonzero(measured)},
                                 rig_center=rig_center, rig_radius=rig_radius)
        shift_mm = float(np.linalg.norm(T[:3, 3] - world_from_board[:3, 3]) * 1e3)
        for k, p in refined.items():
            positions[k] = p
            miss[k] = rms[k]
        world_from_board = T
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
    return LightsResult(positions, directions, measured, rays, dark, miss, moved, notes, world_from_board, shift_mm)


def olat_images(shots, polarization: str) -> dict[int, np.ndarray]:
    """LED index -> mono image of one camera's OLAT photographs in ``polarization``."""
    out = {}
    for (pattern, pol), img in shots.images.items():
        if pol == polarization and pattern.startswith("led:"):
            k = int(pattern[4:])
            out[k] = channel_mean(img) if img.ndim == 3 else img
    return out


__all__ = ["solve_lights", "highlight", "closest_point", "olat_images", "olat_pattern", "LightsResult"]
