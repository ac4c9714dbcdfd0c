"""The rig file (messages/rig.py) and the lens model (messages/geometry.py), against OpenCV."""

import cv2
import numpy as np
import pytest

from lightstage.messages.geometry import (from_opencv_intrinsics, intrinsics_matrix, look_at_pose, pixel_rays, project_points,
                               to_opencv_intrinsics, undistort_normalised, distort_normalised)
from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import compile_program, pattern_set, program_from_emission
from lightstage.messages.rig import RigCamera, RigError, from_layout, load_rig, parse_rig

DIST = (-0.21, 0.07, 0.0012, -0.0008, -0.01)


def test_projection_matches_opencv_with_distortion():
    rng = np.random.default_rng(1)
    K = intrinsics_matrix(1500.0, 1490.0, 321.3, 243.7)
    pose = look_at_pose([0.1, 0.2, 1.0])
    pts = rng.uniform(-0.2, 0.2, (200, 3))
    ours = project_points(K, pose, pts, DIST)
    cam_from_world = np.linalg.inv(pose)
    rvec, _ = cv2.Rodrigues(cam_from_world[:3, :3])
    cv, _ = cv2.projectPoints(pts, rvec, cam_from_world[:3, 3], to_opencv_intrinsics(K), np.array(DIST))
    # our pixel centres sit at +0.5 (messages/geometry.py); OpenCV's at integers
    assert np.max(np.abs(ours - 0.5 - cv.reshape(-1, 2))) < 1e-6


def test_undistort_inverts_distort_across_the_frame():
    x, y = np.meshgrid(np.linspace(-0.25, 0.25, 41), np.linspace(-0.19, 0.19, 31))
    xd, yd = distort_normalised(x, y, DIST)
    xu, yu = undistort_normalised(xd, yd, DIST)
    assert max(np.abs(xu - x).max(), np.abs(yu - y).max()) < 1e-9


def test_pixel_rays_pass_through_the_pixels_they_belong_to():
    K = intrinsics_matrix(800.0, 800.0, 80.0, 60.0)
    pose = look_at_pose([0.0, 0.0, 1.0])
    rays = pixel_rays(K, pose, 120, 160, distortion=DIST)
    pts = pose[:3, 3] + rays.reshape(-1, 3) * 0.9
    uv = project_points(K, pose, pts, DIST)
    u, v = np.meshgrid(np.arange(160) + 0.5, np.arange(120) + 0.5)
    assert np.max(np.abs(uv - np.stack([u.ravel(), v.ravel()], 1))) < 1e-6


def test_opencv_intrinsics_convert_both_ways():
    K = intrinsics_matrix(1000.0, 1001.0, 320.0, 240.0)
    assert np.allclose(from_opencv_intrinsics(to_opencv_intrinsics(K)), K)
    assert to_opencv_intrinsics(K)[0, 2] == 319.5


def _rig():
    lay = even_layout(radius=1.0)
    cam = RigCamera("cam0", (640, 480), (1600.0, 1600.0, 320.0, 240.0), tuple(look_at_pose([0, 0, 1.0]).ravel()),
                    DIST, specular_leak=0.012, diffuse_leak=0.03)
    return from_layout(lay, cameras={"cam0": cam})


def test_rig_round_trip_keeps_patterns_and_hash(tmp_path):
    rig = _rig()
    rng = np.random.default_rng(2)
    moved = rig.with_lights(positions=rig.directions * rng.uniform(0.97, 1.03, (rig.n, 1)),
                            channel_gains=rng.uniform(0.7, 1.3, (rig.n, 3)),
                            present=np.arange(rig.n) != 5).with_calibration("lights", {"measured": 150})
    path = moved.save(tmp_path / "rig.yaml")
    back = load_rig(path)
    assert back.hash == moved.hash and back.hash != rig.hash
    assert np.array_equal(back.channel_gains, moved.channel_gains) and not back.present[5]
    assert back.cameras["cam0"].distortion == DIST and back.cameras["cam0"].specular_leak == 0.012
    assert back.calibrations["lights"]["measured"] == 150
    # the same measured layout compiles the same patterns: every drive level identical
    a = compile_program(back.layout(), pattern_set("isotropic"))
    b = compile_program(moved.layout(), pattern_set("isotropic"))
    assert np.array_equal(a.levels, b.levels)
    assert back.channel_balance() != [1.0, 1.0, 1.0]


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("lightstage-rig/1", "lightstage-rig/9"), "is not 'lightstage-rig/1'"),
    (lambda t: t.replace('"gain": 1.0', '"gain": -1.0', 1), "must be > 0"),
    (lambda t: t.replace('  - {"position":', '  - {"direction": [0, 0, 1], "position":', 1), "one of them"),
    (lambda t: t.replace('"gain": 1.0', '"gain": [1.0, 2.0]', 1), "one number or 3"),
    (lambda t: t.replace("radius: 1.0", "radius: 1.0\nlenses: 3"), "lenses"),
    (lambda t: t.replace("size: [640, 480]", "size: [640]"), "size"),
])
def test_bad_rig_files_are_refused_with_the_line(edit, message):
    text = edit(_rig().to_yaml())
    with pytest.raises(RigError, match=message) as err:
        parse_rig(text, "rig.yaml")
    assert "rig.yaml:" in str(err.value)


def test_a_bent_pose_is_refused():
    cam = _rig().cameras["cam0"]
    bent = [float(x) for x in cam.pose]
    bent[0] = 2.0
    text = _rig().to_yaml().replace(str([float(x) for x in cam.pose]).replace("'", ""),
                                    str(bent).replace("'", ""))
    with pytest.raises(RigError, match="rigid transform"):
        parse_rig(text, "rig.yaml")


def test_program_from_emission_decodes_a_foreign_rigs_drive():
    """A foreign rig shows its own emission (here its patterns bent by a gamma and quantised to 8 bits):
    the decoder built on that emission recovers the moments of what it photographs; the rig's own decoder,
    applied to those photographs, does not."""
    lay = even_layout(radius=1.0)
    pats = pattern_set("isotropic")
    own = compile_program(lay, pats)
    shown = np.round((own.emission / own.emission.max()) ** 1.3 * 255) / 255 * own.emission.max()
    foreign = program_from_emission(lay, pats, shown)
    assert np.allclose(foreign.emission, shown)
    rng = np.random.default_rng(3)
    errors = {"foreign": [], "own": []}
    for _ in range(20):  # smooth reflectances over the sphere: f(w) = max(0, 1 + a . w)
        a = rng.normal(size=3) * 0.5
        f = np.maximum(0.0, 1.0 + lay.directions @ a)
        photographs = shown @ f
        truth = foreign.targets @ f
        for name, prog in (("foreign", foreign), ("own", own)):
            errors[name].append(np.abs(prog.decode @ photographs - truth).max() / np.abs(truth).max())
    assert max(errors["foreign"]) < 0.05 < min(errors["own"])
