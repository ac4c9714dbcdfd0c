"""Camera conventions every node agrees on: pinhole intrinsics, poses, per-pixel rays.

* World (light-stage) frame: x right, y up, z towards the default camera;
  the subject sits at the origin.
* Camera frame (OpenCV): x right, y down, z forward (into the scene).
* ``K`` is the 3x3 intrinsic matrix in pixels; pixel ``(u, v)`` has its
  centre at ``(u + 0.5, v + 0.5)`` (OpenCV puts it at ``(u, v)``: its
  ``cx, cy`` are ours minus 0.5, see :func:`from_opencv_intrinsics`).
* ``pose`` is the 4x4 world-from-camera transform ``[[R, t], [0, 1]]``:
  ``t`` is the camera centre in world coordinates.

* ``distortion`` is OpenCV's (k1, k2, p1, p2[, k3]) lens model on normalised
  coordinates (x, y) = ((u - cx) / fx, (v - cy) / fy) of the *ideal* pinhole:
  r^2 = x^2 + y^2, radial = 1 + k1 r^2 + k2 r^4 + k3 r^6,
  x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2),
  y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y.
  Empty (or all zero): an ideal pinhole.

For a pinhole camera the unit vector from a surface point to the camera
centre is the negated pixel ray direction, whatever the depth, so per-pixel
view vectors need only ``K``, ``distortion`` and ``pose``: the pipeline never
resamples photographs, it undistorts the pixel coordinates its rays come from.

Reference: Brown, "Decentering distortion of lenses", 1966; OpenCV's
``calib3d`` documentation for the coefficient order.
"""

from __future__ import annotations

import numpy as np


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def from_opencv_intrinsics(K_cv) -> np.ndarray:
    """OpenCV's camera matrix (pixel centres at integers) in this module's convention."""
    K = np.array(K_cv, dtype=np.float64).reshape(3, 3)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def to_opencv_intrinsics(K) -> np.ndarray:
    K = np.array(K, dtype=np.float64).reshape(3, 3)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def look_at_pose(eye, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World-from-camera pose of a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at_pose: view direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # points down in the image
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


def distortion_coefficients(distortion) -> np.ndarray:
    """(k1, k2, p1, p2, k3) as five floats; ValueError for another length or a non-finite value."""
    d = np.asarray([] if distortion is None else distortion, dtype=np.float64).ravel()
    if d.size not in (0, 4, 5):
        raise ValueError(f"distortion must be [k1, k2, p1, p2] or [k1, k2, p1, p2, k3], got {d.size} values")
    if not np.all(np.isfinite(d)):
        raise ValueError("distortion coefficients must be finite")
    return np.concatenate([d, np.zeros(5 - d.size)])


def distort_normalised(x, y, distortion):
    """Ideal normalised coordinates -> distorted ones (the lens model of the module docstring)."""
    k1, k2, p1, p2, k3 = distortion_coefficients(distortion)
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort_normalised(xd, yd, distortion, *, iterations: int = 20):
    """Distorted normalised coordinates -> ideal ones, by the fixed-point iteration
    x <- (x_d - tangential(x)) / radial(x) (converges for the distortion of real lenses;
    residual below 1e-9 within the image for |k1| < 0.5)."""
    k1, k2, p1, p2, k3 = distortion_coefficients(distortion)
    x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x_new, y_new = (xd - dx) / radial, (yd - dy) / radial
        change = max(float(np.max(np.abs(x_new - x), initial=0.0)), float(np.max(np.abs(y_new - y), initial=0.0)))
        x, y = x_new, y_new
        if change < 1e-13:  # converged (the residual shrinks geometrically)
            break
    return x, y


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if abs(K[1, 0]) > 0 or abs(K[2, 0]) > 0 or abs(K[2, 1]) > 0 or K[2, 2] != 1:
        raise ValueError(f"intrinsics must be upper triangular with K[2,2] = 1, got {K.tolist()}")
    return K


def ray_matrix(K, pose) -> np.ndarray:
    """A = R K^-1 (3, 3): without lens distortion the unnormalised ray through continuous pixel coordinates
    (u, v) is A @ (u, v, 1) (see :func:`pixel_rays`, whose arithmetic a compiled caller repeats from this A)."""
    R = np.asarray(pose, dtype=np.float64).reshape(4, 4)[:3, :3]
    return R @ np.linalg.inv(_check_K(K))


def pixel_rays(K, pose, height: int, width: int, *, rows: slice | None = None, distortion=None,
               dtype=np.float64, subsample: int = 1) -> np.ndarray:
    """Unit ray directions in world coordinates, shape (h, w, 3).

    ``rows`` restricts to a band of image rows (tiled processing). Without
    distortion, K is upper triangular, so each world component is a column
    term plus a row term: d_j = (R K^-1)_j0 (u + 1/2) + (R K^-1)_j1 (v + 1/2)
    + (R K^-1)_j2. With ``distortion`` the pixel centres are first undistorted
    (:func:`undistort_normalised`). ``subsample`` > 1 gives the rays of an
    s x s grid inside every pixel (shape (h s, w s, 3)), for supersampled rendering.
    """
    K = _check_K(K)
    R = np.asarray(pose, dtype=np.float64).reshape(4, 4)[:3, :3]
    r0, r1 = (0, height) if rows is None else (rows.start or 0, rows.stop if rows.stop is not None else height)
    s = int(subsample)
    u = (np.arange(width * s, dtype=np.float64) + 0.5) / s
    v = (np.arange(r0 * s, r1 * s, dtype=np.float64) + 0.5) / s
    d = np.empty((len(v), len(u), 3), dtype=dtype)
    coef = distortion_coefficients(distortion)
    if not coef.any():
        A = ray_matrix(K, pose)
        for j in range(3):
            d[..., j] = (A[j, 1] * v + A[j, 2])[:, None] + (A[j, 0] * u)[None, :]
    else:
        fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        yd = ((v - cy) / fy)[:, None] + np.zeros(len(u))[None, :]
        xd = (u[None, :] - cx - skew * yd * fy) / fx
        x, y = undistort_normalised(xd, yd, coef)
        for j in range(3):
            d[..., j] = R[j, 0] * x + R[j, 1] * y + R[j, 2]
    d *= (1.0 / np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2))[..., None]
    return d


def rays_at(K, pose, uv, distortion=None) -> np.ndarray:
    """Unit world rays (n, 3) through continuous pixel coordinates ``uv`` (n, 2); the inverse of
    :func:`project_points` (a pixel's centre is at +0.5)."""
    K = _check_K(K)
    R = np.asarray(pose, dtype=np.float64).reshape(4, 4)[:3, :3]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = undistort_normalised(xd, yd, distortion_coefficients(distortion))
    d = np.stack([x, y, np.ones_like(x)], axis=1) @ R.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def view_vectors(K, pose, height: int, width: int, *, rows: slice | None = None, distortion=None,
                 dtype=np.float64) -> np.ndarray:
    """Unit vectors from each pixel's surface point towards the camera centre (h, w, 3)."""
    d = pixel_rays(K, pose, height, width, rows=rows, distortion=distortion, dtype=dtype)
    np.negative(d, out=d)
    return d


def project_points(K, pose, points, distortion=None) -> np.ndarray:
    """Pixel coordinates (n, 2) of world points (n, 3) (continuous: a pixel's centre is at +0.5)."""
    K = _check_K(K)
    P = np.asarray(pose, dtype=np.float64).reshape(4, 4)
    X = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - P[:3, 3]) @ P[:3, :3]  # camera frame
    x, y = distort_normalised(X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], distortion)
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1)


def camera_center(pose) -> np.ndarray:
    return np.asarray(pose, dtype=np.float64).reshape(4, 4)[:3, 3].copy()


def flat(K_or_pose) -> list[float]:
    """Row-major list of a matrix, the form Frame messages carry."""
    return [float(x) for x in np.asarray(K_or_pose, dtype=np.float64).ravel()]
