"""Calibration targets for the simulator: a ChArUco board, and the light fixture (board + balls).

Scenes (registered in :data:`scenes.SCENES`):

* ``charuco``: the board of :mod:`messages.targets` at ``pose`` (16 values,
  world-from-board; default: the origin view), a matte print (Lambertian,
  ink 0.03, paper 0.8, a one-square white margin);
* ``fixture``: the same board with the fixture's chrome balls (Torrance-
  Sparrow with Beckmann m 0.02 and a metal's nearly flat Fresnel: ior 30,
  F0 0.875) and its white Lambertian ball, at ``pose``.

The board is textured by bilinear lookup in its printed image; render with
``SimCamera.supersample`` > 1 so that its edges integrate over each pixel as
a sensor's do (sub-pixel corners need it: at 1 ray per pixel ChArUco corners
come out 0.3 px off, at 4 x 4 within 0.06 px). :func:`board_views` makes the
poses of a calibration sequence.
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.targets import Board, Fixture, Sphere
from .scenes import Scene, SimCamera, _empty, _orthonormal_tangent, _paint

INK, PAPER = 0.03, 0.8
CHROME_M, CHROME_IOR = 0.02, 30.0
_TEXTURES: dict = {}


def _board_from(options: dict | None) -> Board:
    if not options:
        return Board()
    return Board(tuple(options.get("squares", Board.squares)), float(options.get("square_m", Board.square_m)),
                 float(options.get("marker_m", Board.marker_m)), str(options.get("dictionary", Board.dictionary)))


def _texture(board: Board, ppm: float) -> np.ndarray:
    key = (board, ppm)
    if key not in _TEXTURES:
        _TEXTURES.clear()
        img = board.image(ppm).astype(np.float32) / 255.0
        _TEXTURES[key] = INK + (PAPER - INK) * img
    return _TEXTURES[key]


def _board_hits(cam: SimCamera, board: Board, world_from_board: np.ndarray, rays: np.ndarray):
    """(t, albedo) of every ray on the board's plane: t = inf off the board (and its margin) or behind it."""
    T = np.asarray(world_from_board, dtype=np.float64)
    R, p0 = T[:3, :3], T[:3, 3]
    normal = R[:, 2]  # board z, into the board: the printed side faces -z
    o = np.asarray(cam.pose)[:3, 3]
    denom = rays @ normal
    front = denom > 1e-9  # looking along +z of the board: at its printed face
    t = np.where(front, ((p0 - o) @ normal) / np.where(front, denom, 1.0), np.inf)
    X = o + rays * np.where(np.isfinite(t), t, 0.0)[..., None]
    local = (X - p0) @ R  # board coordinates
    w, h = board.size_m
    m = board.square_m
    on = np.isfinite(t) & (t > 0) & (local[..., 0] >= -m) & (local[..., 0] <= w + m) & \
        (local[..., 1] >= -m) & (local[..., 1] <= h + m)
    ppm = 6000.0
    tex = _texture(board, ppm)
    u = local[..., 0] * ppm - 0.5
    v = local[..., 1] * ppm - 0.5
    inside = on & (u >= 0) & (v >= 0) & (u < tex.shape[1] - 1) & (v < tex.shape[0] - 1)
    albedo = np.full(t.shape, PAPER, np.float32)  # the white margin
    ui, vi = u[inside], v[inside]
    u0, v0 = np.floor(ui).astype(int), np.floor(vi).astype(int)
    fu, fv = (ui - u0).astype(np.float32), (vi - v0).astype(np.float32)
    albedo[inside] = (tex[v0, u0] * (1 - fu) * (1 - fv) + tex[v0, u0 + 1] * fu * (1 - fv)
                      + tex[v0 + 1, u0] * (1 - fu) * fv + tex[v0 + 1, u0 + 1] * fu * fv)
    return np.where(on, t, np.inf), albedo, normal


def charuco(cam: SimCamera, *, pose=None, board: dict | None = None) -> Scene:
    """The board alone. Its print is filtered over each pixel at the camera's supersampling and the
    scene is then shaded once per pixel: for a flat matte board the irradiance is constant across a
    pixel, so this equals shading every sub-sample, at a fraction of the cost."""
    from dataclasses import replace

    b = _board_from(board)
    T = b.world_from_board() if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4)
    s_fine = cam.supersample
    fine_t, fine_albedo, normal = _board_hits(cam, b, T, cam.rays())
    pixel_cam = replace(cam, supersample=1)
    rays = pixel_cam.rays()
    t, _, _ = _board_hits(pixel_cam, b, T, rays)
    h, w = cam.height, cam.width
    cover = np.isfinite(fine_t).reshape(h, s_fine, w, s_fine).mean(axis=(1, 3))
    albedo = np.where(np.isfinite(fine_t), fine_albedo, 0.0).reshape(h, s_fine, w, s_fine).mean(axis=(1, 3))
    o = np.asarray(cam.pose)[:3, 3]
    s = _empty(pixel_cam)
    hit = np.isfinite(t) & (cover > 0)
    s["mask"] = hit
    X = o + rays * np.where(hit, t, 0.0)[..., None]
    n = np.broadcast_to(-normal, X[hit].shape)
    _paint(s, hit, position=X[hit], normal=n, tangent=_orthonormal_tangent(n.copy(), np.broadcast_to(
        T[:3, 0], n.shape).copy()), rho_d=albedo[hit][:, None], rho_s=0.0, m1=0.3, m2=0.3)
    return Scene("charuco", pixel_cam, options={"pose": T.ravel().tolist(), "board": board or {}}, **s)


def fixture(cam: SimCamera, *, pose=None, target: dict | None = None) -> Scene:
    """The light fixture: its board and spheres at ``pose`` (world-from-board)."""
    fx = fixture_from(target)
    T = fx.board.world_from_board() if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4)
    rays = cam.rays()
    o = np.asarray(cam.pose)[:3, 3]
    t_board, albedo, normal = _board_hits(cam, fx.board, T, rays)
    centers = fx.centers_in(T)
    best_t, best_i = t_board.copy(), np.full(t_board.shape, -1)
    for i, (c, sp) in enumerate(zip(centers, fx.spheres)):
        oc = o - c
        b = rays @ oc
        disc = b * b - (oc @ oc - sp.radius ** 2)
        ok = disc >= 0
        t = np.where(ok, -b - np.sqrt(np.where(ok, disc, 0.0)), np.inf)
        closer = (t > 1e-9) & (t < best_t)
        best_t = np.where(closer, t, best_t)
        best_i = np.where(closer, i, best_i)
    s = _empty(cam)
    hit = np.isfinite(best_t)
    s["mask"] = hit
    X = o + rays * np.where(hit, best_t, 0.0)[..., None]
    on_board = hit & (best_i < 0)
    nb = np.broadcast_to(-normal, X[on_board].shape).copy()
    _paint(s, on_board, position=X[on_board], normal=nb,
           tangent=_orthonormal_tangent(nb, np.broadcast_to(T[:3, 0], nb.shape).copy()),
           rho_d=albedo[on_board][:, None], rho_s=0.0, m1=0.3, m2=0.3)
    for i, (c, sp) in enumerate(zip(centers, fx.spheres)):
        sel = hit & (best_i == i)
        n = (X[sel] - c) / sp.radius
        tangent = _orthonormal_tangent(n, np.cross(np.broadcast_to([0.0, 1.0, 0.0], n.shape), n))
        if sp.kind == "chrome":
            f0 = ((CHROME_IOR - 1) / (CHROME_IOR + 1)) ** 2
            _paint(s, sel, position=X[sel], normal=n, tangent=tangent, rho_d=0.0, rho_s=f0, m1=CHROME_M,
                   m2=CHROME_M)
        else:
            _paint(s, sel, position=X[sel], normal=n, tangent=tangent, rho_d=sp.albedo, rho_s=0.0, m1=0.3, m2=0.3)
    segment = np.where(hit, best_i, -2)  # -1: the board, -2: nothing
    return Scene("fixture", cam, ior=CHROME_IOR, options={"pose": T.ravel().tolist(), "target": target or {}},
                 segment=segment, **s)


def fixture_from(target: dict | None) -> Fixture:
    """A Fixture from a scene's ``target`` option (the target file's fields; empty: the default)."""
    if not target:
        return Fixture()
    spheres = tuple(Sphere(str(s["kind"]), tuple(float(x) for x in s["center"]), float(s["radius"]),
                           float(s.get("albedo", 0.8))) for s in target.get("spheres", []))
    return Fixture(_board_from(target.get("board")), spheres or Fixture().spheres)


def target_options(fx: Fixture) -> dict:
    """The scene option describing a fixture (what :func:`fixture_from` reads)."""
    b = fx.board
    return {"board": {"squares": list(b.squares), "square_m": b.square_m, "marker_m": b.marker_m,
                      "dictionary": b.dictionary},
            "spheres": [{"kind": s.kind, "center": list(s.center), "radius": s.radius, "albedo": s.albedo}
                        for s in fx.spheres]}


def board_views(board: Board, count: int, *, seed: int = 0, max_tilt_deg: float = 45.0,
                max_offset_m: float = 0.12, world_from_origin=None) -> list[np.ndarray]:
    """``count`` world-from-board poses of a calibration sequence: the origin view first, then the board
    tilted up to ``max_tilt_deg`` about random in-plane axes, turned up to 25 deg about its normal and moved
    up to ``max_offset_m`` (each view seeded, so a sequence can be captured again)."""
    origin = board.world_from_board() if world_from_origin is None else np.asarray(world_from_origin, float)
    out = [origin]
    rng = np.random.default_rng(seed)
    for _ in range(count - 1):
        axis = rng.normal(size=3)
        axis[2] = 0.0
        axis /= np.linalg.norm(axis)
        tilt = np.radians(rng.uniform(15.0, max_tilt_deg))
        spin = np.radians(rng.uniform(-25.0, 25.0))
        R = _rotation(axis, tilt) @ _rotation(np.array([0.0, 0.0, 1.0]), spin)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = rng.uniform(-max_offset_m, max_offset_m, 3) * np.array([1.0, 0.8, 1.0])
        out.append(T @ origin)
    return out


def facing(board: Board, eye) -> np.ndarray:
    """The origin view turned about the subject centre so that the board faces a camera at ``eye``."""
    T = board.world_from_board()
    n0 = np.array([0.0, 0.0, 1.0])  # the origin view faces +z
    n1 = np.asarray(eye, dtype=np.float64) / np.linalg.norm(eye)
    axis = np.cross(n0, n1)
    if np.linalg.norm(axis) < 1e-9:
        return T
    turn = np.eye(4)
    turn[:3, :3] = _rotation(axis / np.linalg.norm(axis), float(np.arccos(np.clip(n0 @ n1, -1, 1))))
    return turn @ T


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula."""
    k = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
