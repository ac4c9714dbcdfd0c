"""Camera response curves: recovered from simulated 8-bit sweeps through known curves, and what they give the maps."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.messages.types import Frame
from lightstage.nodes.camera.response import ResponseCurve, ResponseError, calibrate
from lightstage.nodes.camera.sim.render import expose
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera
from lightstage.nodes.roughness.pipeline import SessionInfo, process
from lightstage.nodes.separator.separate import separate
from tests.conftest import ROOT

S = SensorParams()
PATTERNS = pattern_set("isotropic")
TIMES = list(np.geomspace(0.002, 0.6, 16))


def srgb(v):
    v = np.clip(v, 0, 1)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)


def s_curve(v):
    """A film-like curve: soft toe, steep middle, soft shoulder (what a camera's picture style looks like)."""
    return (1 - np.cos(np.pi * np.clip(v, 0, 1) ** 0.45)) / 2


def camera_8bit(radiance, t, curve, rng):
    """The 8-bit camera: a linear sensor with shot and read noise, then the curve, then rounding."""
    dn = expose(radiance, exposure_s=t, gain=1.0, radiance_scale=S.radiance_scale, black_level=0.0, bit_depth=16,
                e_per_dn=S.e_per_dn, read_noise_dn=S.read_noise_dn, rng=rng, float_output=True)
    return np.rint(255 * curve(np.clip(dn / 65535.0, 0, 1))).astype(np.uint8)


def inverse(curve):
    v = np.linspace(0, 1, 400001)
    return np.interp(np.arange(256) / 255, curve(v), v)


@pytest.fixture(scope="module")
def chart_radiance():
    """A calibration target: the chart of spheres under every LED (a wide spread of radiances)."""
    rig = SimRig("sweep", "cam0", SimCamera(256, 256), even_layout(), PATTERNS, 16, {"name": "chart"}, S)
    return rig.radiance("full", "parallel")


def sweep(radiance, curve, seed=0):
    rng = np.random.default_rng(seed)
    return [camera_8bit(radiance, t, curve, rng) for t in TIMES]


@pytest.mark.parametrize("name,curve", [("srgb", srgb), ("s_curve", s_curve)])
def test_recovered_curve_is_within_1_percent_over_its_usable_range(chart_radiance, name, curve):
    c = calibrate(sweep(chart_radiance, curve), TIMES)
    lo, hi = c.usable
    assert hi - lo >= 150, c.usable  # most of the codes are trusted
    truth = inverse(curve)
    est = c.table.mean(axis=1)
    z = np.arange(lo, hi + 1)
    err = np.abs(est[z] / est[128] / (truth[z] / truth[128]) - 1)
    assert err.max() < 0.01, (name, float(err.max()), c.usable)
    assert c.residual < 0.01


def maps_errors(rig, frames_of):
    frames = {}
    steps = [(pol, pat) for pol in ("cross", "parallel") for pat in PATTERNS]
    for step, (pol, pat) in enumerate(steps):
        frames[(pat, pol)] = Frame(camera="c", pattern=pat, polarization=pol, step=step, exposure_s=S.exposure_s,
                                   gain=1.0, intrinsics=[], pose=[], backend="t", session="s",
                                   **frames_of(rig.radiance(pat, pol)))
    seps = {p: separate(frames[(p, "cross")], frames[(p, "parallel")]) for p in PATTERNS}
    cam = rig.camera
    info = SessionInfo("s", "c", even_layout(), PATTERNS, 16, cam.K, cam.pose, noise=seps["full"].noise)
    maps = process(info, seps, out_root=None)[0].maps
    sc = rig.scene
    valid = maps["valid"].astype(bool) & sc.mask
    n, gt = maps["specular_normal"][valid].astype(float), sc.normal[valid]
    normal = np.degrees(np.arctan2(np.linalg.norm(np.cross(n, gt), axis=-1), np.sum(n * gt, -1)))
    m = np.abs(maps["beckmann_m"][valid] / sc.m1[valid] - 1)
    return float(np.median(normal)), float(np.median(m)), float(valid.sum() / sc.mask.sum())


def test_maps_from_linearised_8_bit_frames_are_within_2x_of_the_16_bit_maps(chart_radiance):
    # a glossy sphere: its specular is 3x its diffuse (for a dielectric, whose specular is a few percent of the
    # diffuse, 8-bit quantisation of parallel - cross leaves little: see the README's Cameras section)
    rig = SimRig("r", "cam0", SimCamera(128, 128), even_layout(), PATTERNS, 16,
                 {"name": "sphere", "m": 0.2, "rho_s": 0.3, "rho_d": [0.1, 0.1, 0.1]}, S)
    curve = calibrate(sweep(chart_radiance, srgb), TIMES)
    rng = np.random.default_rng(5)

    def sixteen(rad):
        img = expose(rad, exposure_s=S.exposure_s, gain=1.0, radiance_scale=S.radiance_scale, black_level=64.0,
                     bit_depth=16, e_per_dn=S.e_per_dn, read_noise_dn=S.read_noise_dn, rng=rng)
        return dict(black_level=64.0, white_level=65535.0, bit_depth=16, image=img,
                    noise={"e_per_dn": S.e_per_dn, "read_noise_dn": S.read_noise_dn}, radiance_scale=S.radiance_scale)

    def eight(rad):
        lin = curve.apply(camera_8bit(rad, S.exposure_s, srgb, rng))
        return dict(black_level=0.0, white_level=curve.white, bit_depth=8, image=lin, noise=curve.noise_model(),
                    radiance_scale=S.radiance_scale * 255 / 65535, linearity="linearised")

    n16, m16, v16 = maps_errors(rig, sixteen)
    n8, m8, v8 = maps_errors(rig, eight)
    assert n8 <= 2 * n16 and m8 <= 2 * m16, ((n16, m16, v16), (n8, m8, v8))
    assert v8 >= 0.8 * v16


def test_curves_refuse_what_they_cannot_use():
    img = np.zeros((4, 4), np.uint8)
    with pytest.raises(ResponseError, match="at least 3 photographs"):
        calibrate([img, img], [0.1, 0.2])
    with pytest.raises(ResponseError, match="share an exposure"):
        calibrate([img, img, img], [0.1, 0.1, 0.2])
    with pytest.raises(ResponseError, match="must be 8-bit"):
        calibrate([img, img, img.astype(np.uint16)], [0.1, 0.2, 0.3])
    with pytest.raises(ResponseError, match="non-decreasing"):
        ResponseCurve.from_dict({"format": "lightstage-response/1", "table": [list(np.arange(256)[::-1])]})


def test_calibrate_response_cli(chart_radiance, tmp_path):
    folder = tmp_path / "sweep"
    folder.mkdir()
    frames = []
    for i, (img, t) in enumerate(zip(sweep(chart_radiance, srgb), TIMES)):
        cv2.imwrite(str(folder / f"t{i:02d}.png"), img[..., ::-1])
        frames.append({"file": f"t{i:02d}.png", "exposure_s": float(t)})
    (folder / "sweep.yaml").write_text(yaml.safe_dump({"format": "lightstage-sweep/1", "camera": "cam0",
                                                       "frames": frames}))
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "calibrate", "response", str(folder)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    curve = ResponseCurve.load(out["response_curve"])
    assert curve.channels == 3 and out["residual"] < 0.01 and curve.usable[1] - curve.usable[0] >= 150
    bad = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "calibrate", "response", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "sweep.yaml: cannot read" in bad.stderr
