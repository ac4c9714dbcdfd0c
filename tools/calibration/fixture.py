"""Where the light fixture is, and what each camera pixel sees of its balls (pure geometry).

:func:`locate` finds the fixture's board in a photograph (``full`` lights) and
places it in the world through the camera's calibrated pose;
:func:`ball_pixels` casts every pixel ray of a camera onto a ball of known
centre and radius: surface point, normal, view vector, and the solid angle of
normals each pixel covers (for integrals over the ball's surface in normal
space, which is where a reflection lobe is symmetric).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightstage.messages.geometry import pixel_rays, project_points
from lightstage.messages.targets import Fixture
from .cameras import Detection, detect
from .frames import CalibrationError


@dataclass
class CameraGeometry:
    """A calibrated camera as the solvers use it (from the rig file)."""

    name: str
    K: np.ndarray
    pose: np.ndarray  # world-from-camera
    distortion: np.ndarray
    size: tuple[int, int]  # (width, height)

    @classmethod
    def from_rig(cls, rig, name: str) -> "CameraGeometry":
        c = rig.camera(name)
        return cls(name, c.K, c.pose_matrix, np.asarray(c.distortion, dtype=np.float64), tuple(c.size))


def locate(image: np.ndarray, cam: CameraGeometry, fixture: Fixture) -> tuple[np.ndarray, dict, Detection]:
    """World-from-board pose of the fixture seen in ``image`` (linear, ``full`` lights), residuals, and the
    board's detected corners."""
    import cv2
    from .cameras import _matrix

    det = detect(image, fixture.board)
    if det is None:
        raise CalibrationError(f"camera {cam.name}: the fixture's board is not found in the photograph (is it in "
                               f"view and lit?)")
    K_cv = cam.K.copy()
    K_cv[0, 2] -= 0.5
    K_cv[1, 2] -= 0.5
    ok, rvec, tvec = cv2.solvePnP(fixture.board.corners[det.ids], det.points, K_cv, cam.distortion,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError(f"camera {cam.name}: no pose for the fixture's board")
    cam_from_board = _matrix(rvec.ravel(), tvec.ravel())
    world_from_board = cam.pose @ cam_from_board
    reproj = project_points(cam.K, cam.pose, fixture.board.corners[det.ids] @ world_from_board[:3, :3].T
                            + world_from_board[:3, 3], cam.distortion) - 0.5 - det.points
    return world_from_board, {"corners": int(len(det.ids)),
                              "rms_px": round(float(np.sqrt(np.mean(np.sum(reproj ** 2, axis=1)))), 4)}, det


def locate_all(images: dict[str, np.ndarray], cams: dict[str, CameraGeometry], fixture: Fixture
               ) -> tuple[np.ndarray, dict, dict[str, Detection]]:
    """The fixture's pose from every camera that sees its board (the one with most corners wins; the
    others' disagreement is reported), and each camera's detected corners."""
    poses, notes, dets = {}, {}, {}
    for name, img in images.items():
        try:
            poses[name], notes[name], dets[name] = locate(img, cams[name], fixture)
        except CalibrationError as exc:
            notes[name] = {"error": str(exc)}
    if not poses:
        raise CalibrationError("no camera sees the fixture's board: " + "; ".join(n["error"] for n in notes.values()))
    best = max(poses, key=lambda n: notes[n]["corners"])
    for name, T in poses.items():
        notes[name]["offset_mm_from_" + best] = round(float(np.linalg.norm(T[:3, 3] - poses[best][:3, 3]) * 1e3), 3)
    return poses[best], notes, dets


@dataclass
class BallPixels:
    """The pixels of one camera that see a ball: flat indices, and per pixel X, n, v, normal solid angle."""

    index: np.ndarray  # (p,) flat pixel indices
    X: np.ndarray  # (p, 3) surface points
    n: np.ndarray  # (p, 3) unit normals
    v: np.ndarray  # (p, 3) unit vectors towards the camera
    omega: np.ndarray  # (p,) solid angle of normals within the pixel (sr)
    center: np.ndarray
    radius: float

    @property
    def cos_view(self) -> np.ndarray:
        return np.sum(self.n * self.v, axis=1)


def ball_pixels(cam: CameraGeometry, center, radius: float, *, margin_px: int = 2) -> BallPixels:
    """Ray-cast the camera's pixels around the ball's image onto the ball (see the module docstring)."""
    c = np.asarray(center, dtype=np.float64)
    w, h = cam.size
    o = cam.pose[:3, 3]
    dist = np.linalg.norm(c - o)
    if dist <= radius:
        raise CalibrationError(f"camera {cam.name} is inside a ball")
    uv = project_points(cam.K, cam.pose, c[None], cam.distortion)[0]
    r_px = radius / np.sqrt(dist ** 2 - radius ** 2) * cam.K[0, 0] * 1.3 + margin_px  # generous: distortion
    u0, u1 = int(max(0, np.floor(uv[0] - r_px))), int(min(w, np.ceil(uv[0] + r_px)))
    v0, v1 = int(max(0, np.floor(uv[1] - r_px))), int(min(h, np.ceil(uv[1] + r_px)))
    if u1 - u0 < 3 or v1 - v0 < 3:
        raise CalibrationError(f"camera {cam.name}: the ball at {np.round(c, 3).tolist()} is out of view")
    rays = pixel_rays(cam.K, cam.pose, h, w, rows=slice(v0, v1), distortion=cam.distortion)[:, u0:u1]
    oc = o - c
    b = rays @ oc
    disc = b * b - (oc @ oc - radius ** 2)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0.0))
    X = o + rays * t[..., None]
    n = (X - c) / radius
    # normal solid angle per pixel: |dn/du x dn/dv| by central differences (edge pixels of the disc dropped)
    dn_du = np.gradient(n, axis=1)
    dn_dv = np.gradient(n, axis=0)
    omega = np.linalg.norm(np.cross(dn_du, dn_dv), axis=-1)
    inner = hit.copy()
    inner[1:-1, 1:-1] &= hit[:-2, 1:-1] & hit[2:, 1:-1] & hit[1:-1, :-2] & hit[1:-1, 2:]
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    rows, cols = np.nonzero(inner)
    index = (rows + v0) * w + (cols + u0)
    return BallPixels(index, X[inner], n[inner], -rays[inner], omega[inner], c, float(radius))
