"""Cameras from ChArUco board views: intrinsics, lens distortion, and every camera's pose in the world.

1. Detection (:func:`detect`): OpenCV's ``cv2.aruco.CharucoDetector`` finds
   the markers, interpolates the chessboard corners between them and refines
   them to sub-pixel positions; views with fewer than :data:`MIN_CORNERS` are
   left out.
2. Intrinsics (:func:`calibrate_intrinsics`): Zhang's method as OpenCV's
   ``calibrateCamera`` implements it (the board's planar homographies give a
   closed-form start, then Levenberg-Marquardt on the reprojection error of
   fx, fy, cx, cy, k1, k2, p1, p2, k3 and a pose per view).
3. The world frame and the poses (:func:`solve_rig`): the origin view (the
   board at the subject position facing the front camera,
   :meth:`messages.targets.Board.world_from_board`) fixes the world; every
   camera is placed from its own view of it (or, if it cannot see it, through
   a view it shares with a placed camera), then every camera's intrinsics,
   distortion and pose and every other view's board pose are refined
   together on the reprojection error of every corner in every camera (a
   bundle adjustment: a view two cameras share constrains both).

Pixel coordinates follow OpenCV inside this module (a pixel's centre at
integers); the intrinsics returned are converted to ``messages.geometry``'s
(+0.5). References: Zhang, "A flexible new technique for camera
calibration", PAMI 2000; Garrido-Jurado et al., "Automatic generation and
detection of highly reliable fiducial markers under occlusion", PR 2014.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lightstage.messages.colour import channel_mean
from lightstage.messages.geometry import from_opencv_intrinsics
from lightstage.messages.targets import Board
from .frames import CalibrationError

MIN_CORNERS = 8


@dataclass
class Detection:
    ids: np.ndarray  # (n,) int: ChArUco corner ids
    points: np.ndarray  # (n, 2) float64 pixel coordinates, OpenCV convention


@dataclass
class CameraModel:
    name: str
    size: tuple[int, int]
    K: np.ndarray  # messages.geometry convention
    distortion: np.ndarray  # (5,)
    rms_px: float  # reprojection RMS of the intrinsic calibration
    views: int
    pose: np.ndarray | None = None  # world-from-camera, after solve_rig
    residuals: dict = field(default_factory=dict)


def detect(image: np.ndarray, board: Board) -> Detection | None:
    """ChArUco corners of one linear photograph (None if fewer than MIN_CORNERS are found).

    The markers are found on an 8-bit rendition; the corners are then refined
    (``cornerSubPix``) on the linear grey levels, in a window that stays clear
    of the markers: OpenCV's own refinement, whose window reaches them, is
    biased by up to 0.15 px.
    """
    import cv2
    from .frames import to_u8

    grey = channel_mean(image) if image.ndim == 3 else image
    image_u8 = to_u8(grey)
    refine_grey = grey / max(float(np.percentile(grey, 99.5)), 1e-12)
    params = cv2.aruco.CharucoParameters()
    params.minMarkers = 2
    detector = cv2.aruco.CharucoDetector(board.opencv(), params)
    img = np.ascontiguousarray(image_u8)
    corners, ids, _, _ = detector.detectBoard(img)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    gap = _square_px(corners.reshape(-1, 2), ids.ravel(), board) * (1 - board.marker_m / board.square_m) / 2
    win = int(np.clip(0.8 * gap, 2, 12))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-4)
    corners = cv2.cornerSubPix(np.ascontiguousarray(refine_grey, dtype=np.float32),
                               corners.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1), crit)
    return Detection(ids.ravel().astype(int), corners.reshape(-1, 2).astype(np.float64))


def _square_px(points: np.ndarray, ids: np.ndarray, board: Board) -> float:
    """Median image size of a board square near the detected corners (for the refinement window)."""
    cols = board.squares[0] - 1
    pos = {int(i): p for i, p in zip(ids, points)}
    d = [np.linalg.norm(pos[i] - pos[i + 1]) for i in pos if i + 1 in pos and (i + 1) % cols != 0]
    return float(np.median(d)) if d else 20.0


#: lens models: ``k1k2p1p2`` (k3 held at 0: the usual choice for lenses narrower than ~70 deg, whose k3 board
#: views cannot separate from k1 and k2) or ``full`` (k1, k2, p1, p2, k3: wide lenses, with views reaching the
#: image corners)
DISTORTION_MODELS = ("k1k2p1p2", "full")


def calibrate_intrinsics(name: str, detections: list[Detection], board: Board, size: tuple[int, int], *,
                         model: str = "k1k2p1p2") -> CameraModel:
    """Intrinsics and distortion of one camera from its board views (step 2 of the module docstring)."""
    import cv2

    if len(detections) < 4:
        raise CalibrationError(f"camera {name}: {len(detections)} usable board views; at least 4 are needed "
                               f"(tilted in different directions)")
    obj = board.corners
    object_points = [obj[d.ids].astype(np.float32) for d in detections]
    image_points = [d.points.astype(np.float32) for d in detections]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    flags = cv2.CALIB_FIX_K3 if model == "k1k2p1p2" else 0
    rms, K, dist, _, _ = cv2.calibrateCamera(object_points, image_points, tuple(size), None, None, flags=flags,
                                             criteria=crit)
    dist = np.asarray(dist, dtype=np.float64).ravel()[:5]
    return CameraModel(name, tuple(size), from_opencv_intrinsics(K), np.concatenate([dist, np.zeros(5 - dist.size)]),
                       float(rms), len(detections))


def _cv_K(model: CameraModel) -> np.ndarray:
    K = model.K.copy()
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def _pnp(model: CameraModel, det: Detection, board: Board) -> np.ndarray:
    """camera-from-board 4x4 of one view."""
    import cv2

    ok, rvec, tvec = cv2.solvePnP(board.corners[det.ids], det.points, _cv_K(model), model.distortion,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError(f"camera {model.name}: no board pose for a view")
    return _matrix(rvec.ravel(), tvec.ravel())


def _matrix(rvec, t) -> np.ndarray:
    import cv2

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    T[:3, 3] = t
    return T


def _vector(T) -> np.ndarray:
    import cv2

    return np.concatenate([cv2.Rodrigues(np.asarray(T)[:3, :3])[0].ravel(), np.asarray(T)[:3, 3]])


def _project(points_cam: np.ndarray, K_cv: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's projection (pinhole, then k1 k2 p1 p2 k3), vectorised."""
    x, y = points_cam[:, 0] / points_cam[:, 2], points_cam[:, 1] / points_cam[:, 2]
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K_cv[0, 0] * xd + K_cv[0, 1] * yd + K_cv[0, 2], K_cv[1, 1] * yd + K_cv[1, 2]], axis=1)


def solve_rig(detections: dict[str, dict[int, Detection]], board: Board, sizes: dict[str, tuple[int, int]], *,
              origin_view: int = 0, model: str = "k1k2p1p2") -> dict[str, CameraModel]:
    """Intrinsics of every camera and all poses in the world frame (steps 2-3 of the module docstring).

    ``detections``: camera -> view index -> Detection (a camera may miss views).
    """
    from scipy.optimize import least_squares

    models = {}
    for cam, views in detections.items():
        models[cam] = calibrate_intrinsics(cam, list(views.values()), board, sizes[cam], model=model)
    world_from_board = {origin_view: board.world_from_board()}
    world_from_cam: dict[str, np.ndarray] = {}
    pending = set(models)
    while pending:  # place cameras through the origin view, then through views placed cameras share
        placed_any = False
        for cam in sorted(pending):
            shared = [v for v in detections[cam] if v in world_from_board]
            if not shared:
                continue
            v = origin_view if origin_view in shared else shared[0]
            world_from_cam[cam] = world_from_board[v] @ np.linalg.inv(_pnp(models[cam], detections[cam][v], board))
            pending.discard(cam)
            placed_any = True
            for w, det in detections[cam].items():
                if w not in world_from_board:
                    world_from_board[w] = world_from_cam[cam] @ _pnp(models[cam], det, board)
        if not placed_any:
            raise CalibrationError(f"camera(s) {', '.join(sorted(pending))} share no board view with the origin "
                                   f"view or a placed camera: they cannot be put in the world frame")
    cams = sorted(models)
    views = sorted(v for v in world_from_board if v != origin_view)
    obs = [(ci, v, detections[c][v]) for ci, c in enumerate(cams) for v in sorted(detections[c])]
    n_dist = 5 if model == "full" else 4
    n_cam = 6 + 4 + n_dist  # pose, fx fy cx cy, distortion

    def intrinsics_of(x, i):
        b = n_cam * i + 6
        fx, fy, cx, cy = x[b:b + 4]
        dist = np.concatenate([x[b + 4:b + 4 + n_dist], np.zeros(5 - n_dist)])
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), dist

    def unpack(x):
        cam_from_world = {c: _matrix(x[n_cam * i:n_cam * i + 3], x[n_cam * i + 3:n_cam * i + 6])
                          for i, c in enumerate(cams)}
        base = n_cam * len(cams)
        boards = {origin_view: world_from_board[origin_view]}
        for j, v in enumerate(views):
            boards[v] = _matrix(x[base + 6 * j:base + 6 * j + 3], x[base + 6 * j + 3:base + 6 * j + 6])
        return cam_from_world, boards

    def residual(x):
        cam_from_world, boards = unpack(x)
        out = []
        for ci, v, det in obs:
            c = cams[ci]
            K_cv, dist = intrinsics_of(x, ci)
            T = cam_from_world[c] @ boards[v]
            pc = board.corners[det.ids] @ T[:3, :3].T + T[:3, 3]
            out.append((_project(pc, K_cv, dist) - det.points).ravel())
        return np.concatenate(out)

    # every camera's intrinsics and pose, and every board pose, refined together: views two cameras share
    # constrain both cameras' intrinsics (the board is where it is for both)
    x0 = []
    for c in cams:
        K = _cv_K(models[c])
        x0 += [_vector(np.linalg.inv(world_from_cam[c])), [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
               models[c].distortion[:n_dist]]
    x0 = np.concatenate(x0 + [_vector(world_from_board[v]) for v in views])
    sol = least_squares(residual, x0, method="lm", xtol=1e-15, ftol=1e-15, max_nfev=100 * len(x0))
    for i, c in enumerate(cams):
        K_cv, dist = intrinsics_of(sol.x, i)
        models[c].K = from_opencv_intrinsics(K_cv)
        models[c].distortion = dist
    cam_from_world, _ = unpack(sol.x)
    res = residual(sol.x).reshape(-1, 2)
    start = 0
    per_cam: dict[str, list] = {c: [] for c in cams}
    for ci, v, det in obs:
        per_cam[cams[ci]].append(res[start:start + len(det.ids)])
        start += len(det.ids)
    for c in cams:
        r = np.concatenate(per_cam[c])
        m = models[c]
        m.pose = np.linalg.inv(cam_from_world[c])
        m.residuals = {"rms_px": round(float(np.sqrt(np.mean(np.sum(r * r, axis=1)))), 4),
                       "intrinsic_rms_px": round(m.rms_px, 4), "views": m.views,
                       "corners": int(len(r)), "max_px": round(float(np.max(np.linalg.norm(r, axis=1))), 4)}
    return models
