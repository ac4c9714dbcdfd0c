"""The pylon (Basler/GenICam) backend end to end through pylon's camera emulation (PYLON_CAMEMU).

The emulated camera serves the simulator's photographs of a session, one per software trigger in capture
order; the maps must equal those the same photographs give through the library (Mono16: bit for bit; Mono12:
within its quantisation).
"""

import os

import cv2
import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.messages.types import Frame
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera
from lightstage.nodes.roughness.mapfiles import fill_unmeasured, read_maps
from lightstage.nodes.roughness.pipeline import SessionInfo, process
from lightstage.nodes.separator.separate import separate
from lightstage.tools.verbs.capture import capture

pytest.importorskip("pypylon")
SIZE = 64
SENSOR = SensorParams(noise=False)


def photographs():
    cam = SimCamera(SIZE, SIZE)
    patterns = pattern_set("isotropic")
    rig = SimRig("any", "cam0", cam, even_layout(), patterns, 16, {"name": "sphere"}, SENSOR)
    steps = [(pol, pat) for pol in ("cross", "parallel") for pat in patterns]
    out = []
    for step, (pol, pat) in enumerate(steps):
        img = rig.photograph(step, 0, pat, pol, rig.program.levels_of(pat))
        out.append((pat, pol, np.rint(img.mean(axis=2)).astype(np.uint16)))  # what a Mono16 camera sees
    return cam, patterns, out


def library_maps(cam, patterns, shots, shift=0):
    frames = {(pat, pol): Frame(camera="cam0", pattern=pat, polarization=pol, step=0, exposure_s=SENSOR.exposure_s,
                                gain=1.0, black_level=SENSOR.black_level / 2 ** shift,
                                white_level=float((1 << (16 - shift)) - 1), bit_depth=16 - shift, intrinsics=[],
                                pose=[], noise={}, radiance_scale=SENSOR.radiance_scale, backend="lib",
                                image=img >> shift, session="s") for pat, pol, img in shots}
    seps = {pat: separate(frames[(pat, "cross")], frames[(pat, "parallel")]) for pat in patterns}
    info = SessionInfo("s", "cam0", even_layout(), patterns, 16, cam.K, cam.pose, noise=seps["full"].noise)
    return process(info, seps, out_root=None)[0].maps


GRAPH = """\
nodes:
  - name: lights
    type: light_controller
    required: true
    params: {{backend: sim, cameras: [cam0], scene: {{name: sphere}}}}
  - name: cam0
    type: camera
    params:
      backend: pylon
      pixel_format: {fmt}
      emulation_images: "{images}"
      width: {size}
      height: {size}
      exposure_s: 0.05
      gain_db: 0.0
      black_level: {black}
      radiance_scale: 2000000.0
      fov_deg: 32.0
      eye: [0.0, 0.0, 4.0]
  - name: separator
    type: separator
  - name: roughness
    type: roughness
    params: {{output_dir: "{out}"}}
"""


@pytest.mark.parametrize("fmt,shift", [("Mono16", 0), ("Mono12", 4)])
def test_emulated_basler_camera_gives_the_library_maps(launch, tmp_path, fmt, shift):
    cam, patterns, shots = photographs()
    images = tmp_path / "images"
    images.mkdir()
    for i, (_, _, img) in enumerate(shots):
        cv2.imwrite(str(images / f"{i:02d}.png"), img)
    la = launch(GRAPH.format(fmt=fmt, images=images, size=SIZE, out=tmp_path / "maps",
                             black=SENSOR.black_level / 2 ** shift), env={"PYLON_CAMEMU": "1"})
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=90)
    assert res["status"] == "complete", (res, la.output[-3000:])
    maps, side = read_maps(tmp_path / "maps" / res["session"] / "cam0")
    assert side["photometry"]["linearity"] == "linear"
    # the files hold the documented fill where the library has no estimate (NaN)
    ref = {name: fill_unmeasured(name, arr) for name, arr in library_maps(cam, patterns, shots, shift).items()}
    if shift == 0:
        for name, arr in ref.items():
            assert np.array_equal(maps[name], arr.astype(maps[name].dtype)), name
    else:  # 12 bits: the served values are the 16-bit ones >> 4, so the library is given the same
        for name, arr in ref.items():
            assert np.allclose(maps[name], arr, rtol=1e-5, atol=1e-6), name
    assert "camera.linearity" in la.output and "pylon camera open" in la.output


def test_no_camera_says_so_fast(launch, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYLON_CAMEMU"}
    la = launch(GRAPH.format(fmt="Mono12", images="", size=SIZE, out=tmp_path / "maps", black=4.0),
                "lights.ready_timeout_s:=20", env=env)
    client = la.wait_ready(60)
    res = capture(client, maps=False, timeout_s=60)
    assert res["status"] == "aborted" and "no Basler/GenICam camera found" in res["reason"], res


TRIGGERS = """\
import json, time
from types import SimpleNamespace
from lightstage.nodes.camera.backends import CaptureFailed, PylonBackend
from lightstage.nodes.camera.spec import SPEC

def backend(trigger):
    b = PylonBackend(SPEC.resolve_params({"backend": "pylon", "trigger": trigger, "pixel_format": "Mono12",
                                          "width": 64, "height": 48, "exposure_s": 0.001}))
    b.open()
    return b

out = {}
hw = backend("line1")
hw.begin_session(SimpleNamespace(settle_s=0.004))
out["delay_us"] = hw.cam.TriggerDelay.Value
try:
    hw.begin_session(SimpleNamespace(settle_s=1.0))
except CaptureFailed as exc:
    out["too_long"] = str(exc)
hw.close()
sw = backend("software")
settled = time.monotonic() + 0.15
sw.capture(None, settled)
out["returned_after_settled_s"] = time.monotonic() - settled
sw.close()
print(json.dumps(out))
"""


def test_a_hardware_trigger_is_delayed_by_the_settle_time_and_a_software_one_waits_for_it():
    """The state comes at the latch: a Line1 pulse (the LED driver's, at the latch) must expose the settle time
    later, on the camera (TriggerDelay); a software trigger is fired once the lights have settled."""
    import json
    import subprocess
    import sys
    env = {**os.environ, "PYLON_CAMEMU": "1"}  # pylon reads it when its transport layer starts: a fresh process
    run = subprocess.run([sys.executable, "-c", TRIGGERS], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["delay_us"] == pytest.approx(4000.0)
    # the emulated camera delays by at most 10 ms (a real Basler by up to 1 s)
    assert "settle time 1000 ms exceeds the camera's longest trigger delay 10 ms" in out["too_long"]
    assert out["returned_after_settled_s"] >= 0.0  # the emulated frame comes within ms of its trigger
