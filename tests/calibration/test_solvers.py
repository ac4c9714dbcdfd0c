"""Calibration solvers against a simulated rig whose truth the test draws (nodes/camera/sim/perturb.py).

The simulator renders the targets with the perturbed rig (LEDs up to 3 deg off nominal and 1 cm radially,
gains +-30 % with a 5 % colour tint, two dead LEDs, lens distortion, cameras off their nominal intrinsics
and poses, leaky polarizers); the solvers see only the photographs and the nominal rig. The bounds are
the values measured at this configuration (in the comments) with a margin of about a third, so a
regression fails. Highlights are photographed with two exposures merged (a chrome highlight clips 20x over
the white ball; clipped, the lights come out 0.26 deg off instead of 0.07).
"""

import numpy as np
import pytest

from lightstage.messages.geometry import look_at_pose
from lightstage.messages.layouts import even_layout
from lightstage.messages.rig import RigCamera, from_layout
from lightstage.messages.targets import Board, Fixture
from lightstage.nodes.camera.sim.perturb import perturbed_rig
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig, SimTruth
from lightstage.nodes.camera.sim.scenes import SimCamera
from lightstage.tools.calibration.cameras import detect, solve_rig
from lightstage.tools.calibration.fixture import CameraGeometry, locate
from lightstage.tools.calibration.gains import solve_gains
from lightstage.tools.calibration.leaks import leaks_of
from lightstage.tools.calibration.lights import solve_lights
from lightstage.tools.calibration.recipes import camera_views

W, H = 640, 480
EXPOSURE = 0.05


def _linear(img: np.ndarray, sensor: SensorParams) -> np.ndarray:
    return (img.astype(np.float32) - sensor.black_level) / (sensor.exposure_s * sensor.gain * sensor.radiance_scale)


def _nominal(n_leds: int, cameras: dict[str, list[float]]):
    cams = {name: RigCamera(name, (W, H), (2.5 * W, 2.5 * W, W / 2, H / 2), tuple(look_at_pose(eye).ravel()))
            for name, eye in cameras.items()}
    return from_layout(even_layout(n_leds, radius=1.0), cameras=cams)


def _geometry(rig, name):
    return CameraGeometry.from_rig(rig, name)


@pytest.fixture(scope="module")
def fixture_shots():
    """The fixture under full and under each of 60 LEDs, both polarizations, one camera (~20 s to render)."""
    nominal = _nominal(60, {"cam0": [0.0, 0.0, 1.0]})
    truth = perturbed_rig(nominal, seed=11)
    believed = SimCamera(W, H, intrinsics=nominal.cameras["cam0"].intrinsics, pose_rows=nominal.cameras["cam0"].pose,
                         supersample=3)  # 2 aliases the ~1 px wide highlights (0.23 deg instead of 0.11)
    world = SimTruth.from_rig(truth, "cam0", believed)
    sensor = SensorParams(exposure_s=EXPOSURE)
    patterns = ["full"] + [f"led:{k}" for k in range(nominal.n)]
    sim = SimRig("fixture", "cam0", believed, nominal.layout(), patterns, 16, {"name": "fixture"}, sensor, world)
    # pattern by pattern: both polarizations of a pattern share one rendering
    shots = {(p, pol): _hdr(sim, i, p, pol, sensor) for i, p in enumerate(patterns) for pol in ("cross", "parallel")}
    return nominal, truth, shots


def _hdr(sim, step, pattern, pol, sensor, short_s=0.0025):
    """Two exposures merged as a camera's exposure set would be: the long one unless it clipped (a chrome
    highlight clips 20x over; a clipped lobe's centroid moves by a quarter of a degree)."""
    long = sim.photograph(step, 0, pattern, pol)
    short = sim.photograph(step, 0, pattern, pol, exposure_s=short_s, bracket=1)
    clipped = long >= 0.9 * ((1 << sensor.bit_depth) - 1)
    lin_long = _linear(long, sensor)
    lin_short = (short.astype(np.float32) - sensor.black_level) / (short_s * sensor.gain * sensor.radiance_scale)
    return np.where(clipped, lin_short, lin_long)


def _lights(fixture_shots, swap=None):
    nominal, truth, shots = fixture_shots
    g = _geometry(truth, "cam0")  # the cameras calibration's output: tested on its own below
    fx = Fixture()
    T, _, det = locate(shots[("full", "parallel")], g, fx)
    images = {k: shots[(f"led:{k}", "parallel")].mean(axis=-1) for k in range(nominal.n)}
    if swap:
        a, b = swap
        images[a], images[b] = images[b], images[a]
    res = solve_lights({"cam0": images}, {"cam0": g}, fx, T, nominal.positions, rig_center=nominal.center,
                       rig_radius=nominal.radius, subject_center=nominal.center, corners={"cam0": det})
    return res, g, fx


def _angle(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def test_light_directions_from_chrome_balls(fixture_shots):
    nominal, truth, _ = fixture_shots
    res, _, _ = _lights(fixture_shots)
    dead = ~truth.present
    assert np.array_equal(np.flatnonzero(res.dark & dead), np.flatnonzero(dead))  # dead LEDs light no ball
    m = res.measured
    assert m.sum() >= 0.8 * nominal.n  # the rest are behind the balls as the camera sees them (reported)
    err = _angle(res.directions[m], truth.directions[m])
    before = _angle(nominal.directions[m], truth.directions[m])
    assert np.median(before) > 1.0  # the nominal layout is really off
    assert np.median(err) < 0.1  # measured 0.074 (the target: 0.1)
    assert np.max(err) < 0.3  # measured 0.171 (target 0.3)
    assert res.fixture_shift_mm < 1.0 and np.nanmedian(res.residual_px[m]) < 0.02  # measured 0.11 mm, 0.007 px


def test_swapped_channels_are_reported(fixture_shots):
    nominal, _, _ = fixture_shots
    a, b = 30, 12  # both seen; far apart on the sphere
    res, _, _ = _lights(fixture_shots, swap=(a, b))
    assert any(f"LED {a} " in n and f"LED {b} " in n for n in res.notes)


def test_gains_dead_leds_and_leaks(fixture_shots):
    nominal, truth, shots = fixture_shots
    res, g, fx = _lights(fixture_shots)
    centers = fx.centers_in(res.world_from_board)
    (i, white), = fx.of_kind("diffuse")
    images = {k: shots[(f"led:{k}", "cross")] for k in range(nominal.n)}
    gr = solve_gains({"cam0": images}, {"cam0": g}, (centers[i], white.radius), res.positions,
                     subject_center=nominal.center)
    assert np.array_equal(np.flatnonzero(gr.dead), np.flatnonzero(~truth.present))
    ok = gr.measured & ~gr.dead
    assert ok.sum() >= 0.7 * nominal.n  # measured 45 of 60 (58 alive; the rest light too little of the ball)
    true_gains = truth.channel_gains[ok] / truth.channel_gains[ok].mean(axis=0)
    err = np.abs(gr.channel_gains[ok] / true_gains - 1)
    assert np.median(err) < 0.003  # measured 0.0011
    assert np.max(err) < 0.0125  # measured 0.0095 (target 0.01)
    chrome = [(centers[j], s.radius) for j, s in fx.of_kind("chrome")]
    leaks = leaks_of(shots[("full", "cross")], shots[("full", "parallel")], g, chrome, (centers[i], white.radius))
    tc = truth.cameras["cam0"]
    assert abs(leaks["specular_leak"] - tc.specular_leak) < 0.001  # measured 4e-5 (target 0.005)
    assert abs(leaks["diffuse_leak"] - tc.diffuse_leak) < 0.001  # measured 4e-7


def test_cameras_from_charuco_views():
    """Two cameras, thirteen board views (the origin, six facing each camera): intrinsics, distortion and poses in the world frame (~35 s)."""
    nominal = _nominal(60, {"cam0": [0.0, 0.0, 1.0], "cam1": [-0.34, 0.12, 0.93]})
    truth = perturbed_rig(nominal, seed=4)
    board = Board()
    sensor = SensorParams(exposure_s=0.02)
    detections = {c: {} for c in truth.cameras}
    eyes = [c.pose_matrix[:3, 3] for c in nominal.cameras.values()]
    for v, session in enumerate(camera_views(13, board, eyes, seed=3)):
        T = np.asarray(session.scene["pose"]).reshape(4, 4)
        for name, tc in truth.cameras.items():
            cam = SimCamera(W, H, intrinsics=tc.intrinsics, pose_rows=tc.pose, distortion=tc.distortion,
                            supersample=3)
            sim = SimRig(f"v{v}", name, cam, nominal.layout(), ["full"], 16,
                         {"name": "charuco", "pose": T.ravel().tolist()}, sensor)
            det = detect(_linear(sim.photograph(0, 0, "full", "parallel"), sensor), board)
            if det is not None:
                detections[name][v] = det
    assert all(0 in d for d in detections.values())  # the origin view fixes the world
    models = solve_rig(detections, board, {c: (W, H) for c in truth.cameras})
    for name, m in models.items():
        tc = truth.cameras[name]
        got = np.array([m.K[0, 0], m.K[1, 1], m.K[0, 2], m.K[1, 2]])
        assert np.max(np.abs(got / np.asarray(tc.intrinsics) - 1)) < 0.003, name  # target 0.3 %
        assert m.residuals["rms_px"] < 0.2, name
        R = m.pose[:3, :3].T @ tc.pose_matrix[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.1, name
        assert np.linalg.norm(m.pose[:3, 3] - tc.pose_matrix[:3, 3]) < 0.0005, name
