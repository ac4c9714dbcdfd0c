"""Linearity through the real camera node: 16-bit videos linear, 8-bit gamma video flagged, linearised by a curve."""

import json

import cv2
import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.nodes.camera.linearity import assess
from lightstage.nodes.camera.response import ResponseCurve
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera, make_scene
from lightstage.nodes.roughness.mapfiles import read_maps
from tests.camera.test_response import inverse, srgb
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

SIZE = 96
PATTERNS = pattern_set("isotropic")
SCENE = {"name": "sphere", "m": 0.2, "rho_s": 0.3, "rho_d": [0.1, 0.1, 0.1]}
SENSOR = SensorParams(noise=False)


def test_assess_names_what_it_sees():
    dark = np.full((8, 8), 30, np.uint8)
    bright = np.full((8, 8), 200, np.uint8)
    assert assess(np.zeros((4, 4), np.uint16), "linear") == ("linear", [])
    verdict, findings = assess(dark, "unknown")
    assert verdict == "unknown" and "8-bit image" in findings[0]
    verdict, findings = assess(dark, "nonlinear")
    assert verdict == "nonlinear" and any("declare `linearity: linear`" in f for f in findings)
    verdict, findings = assess(bright, "unknown")
    assert verdict == "nonlinear" and any("looks gamma-encoded" in f for f in findings)
    assert assess(bright, "linearised") == ("linearised", [])
    assert assess(np.zeros((4, 4), np.uint16), "nonlinear")[0] == "nonlinear"


def session_frames():
    rig = SimRig("video", "cam0", SimCamera(SIZE, SIZE), even_layout(), PATTERNS, 16, SCENE, SENSOR)
    steps = [(pol, pat) for pol in ("cross", "parallel") for pat in PATTERNS]
    return [rig.photograph(step, 0, pat, pol) for step, (pol, pat) in enumerate(steps)]


def write_video(path, frames, *, depth16: bool):
    if depth16:
        writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 10, (SIZE, SIZE),
                                 [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    else:
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, (SIZE, SIZE), True)
    for f in frames:
        writer.write(f)
    writer.release()


def run_graph(launch, tmp_path, video, *overrides):
    out = tmp_path / "maps"
    la = launch(ROOT / "launch" / "sim_capture.yaml", f"output_dir:={out}", f"resolution:={SIZE}",
                "cam0.backend:=opencv", f"cam0.source:={video}", *overrides)
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=120)
    assert res["status"] == "complete", (res, la.output[-2000:])
    return read_maps(out / res["session"] / "cam0"), la


def valid_fraction(maps):
    truth = make_scene("sphere", SimCamera(SIZE, SIZE), m=0.2)
    return float((maps["valid"].astype(bool) & truth.mask).sum() / truth.mask.sum())


def test_a_16_bit_video_is_read_as_it_is_and_is_linear(launch, tmp_path):
    video = tmp_path / "grey16.mkv"
    write_video(video, [np.rint(f.mean(axis=2)).astype(np.uint16) for f in session_frames()], depth16=True)
    (maps, side), la = run_graph(launch, tmp_path, video, "cam0.black_level:=64.0", "cam0.radiance_scale:=2000000.0")
    assert side["photometry"]["linearity"] == "linear" and valid_fraction(maps) > 0.5
    assert "camera.linearity" in la.output and ": linear" in la.output


def test_an_8_bit_gamma_video_gives_maps_flagged_nonlinear_and_never_valid(launch, tmp_path):
    video = tmp_path / "srgb.mkv"
    frames = [np.rint(255 * srgb((f.astype(float) - 64) / (65535 - 64))).astype(np.uint8)[..., ::-1]
              for f in session_frames()]
    write_video(video, frames, depth16=False)
    (maps, side), la = run_graph(launch, tmp_path, video, "cam0.black_level:=0.0", "cam0.radiance_scale:=0.0")
    assert side["photometry"]["linearity"] == "nonlinear"
    assert not maps["valid"].any() and (maps["flags"] & 128).all()
    assert any("not linear" in w for w in side["warnings"])
    # the camera said so, in the log, on the session's first frame
    assert "camera.linearity" in la.output and "not linear, or not known to be" in la.output
    la.stop()

    # the same video through its response curve (the exact inverse of sRGB here): linearised, valid maps
    table = inverse(srgb) * 255
    curve = ResponseCurve(np.repeat(table[:, None], 3, 1), usable=(0, 255))
    curve.save(tmp_path / "response.json")
    (maps2, side2), _ = run_graph(launch, tmp_path, video, "cam0.black_level:=0.0", "cam0.radiance_scale:=0.0",
                                  f"cam0.response_curve:={tmp_path / 'response.json'}")
    assert side2["photometry"]["linearity"] == "linearised" and valid_fraction(maps2) > 0.5
    assert json.dumps(side2["warnings"]).count("not linear") == 0
