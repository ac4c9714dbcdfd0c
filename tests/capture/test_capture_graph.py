"""The capture graph across real processes: equality with the library, three cameras, backend swaps."""

import re
import time

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.messages.types import Frame
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera
from lightstage.nodes.roughness.mapfiles import fill_unmeasured, read_maps
from lightstage.nodes.roughness.pipeline import SessionInfo, process
from lightstage.nodes.separator.separate import Separated, separate
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

LAUNCH = ROOT / "launch"


def test_graph_maps_equal_the_library_on_the_same_frames(launch, tmp_path):
    out = tmp_path / "maps"
    la = launch(LAUNCH / "sim_capture.yaml", f"output_dir:={out}", "resolution:=128")
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=120)
    assert res["status"] == "complete"
    maps, side = read_maps(out / res["session"] / "cam0")

    # The same frames, made in this process by the sim camera's own code, through the same
    # separation and estimation functions.
    cam = SimCamera(128, 128)
    sensor = SensorParams()  # the camera node's defaults
    patterns = pattern_set("isotropic")
    rig = SimRig(res["session"], "cam0", cam, even_layout(), patterns, 16, {"name": "orange"}, sensor)
    shots = {}
    steps = [(pol, pat) for pol in ("cross", "parallel") for pat in patterns]
    for step, (pol, pat) in enumerate(steps):
        img = rig.photograph(step, 0, pat, pol, rig.program.levels_of(pat))
        shots[(pat, pol)] = Frame(camera="cam0", pattern=pat, polarization=pol, step=step,
                                  exposure_s=sensor.exposure_s, gain=sensor.gain, black_level=sensor.black_level,
                                  white_level=sensor.white_level, bit_depth=16, intrinsics=[], pose=[],
                                  noise=sensor.noise_model(), radiance_scale=sensor.radiance_scale, backend="sim",
                                  image=img, session=res["session"])
    frames = {}
    for pat in patterns:
        s = separate(shots[(pat, "cross")], shots[(pat, "parallel")])
        frames[pat] = Separated(s.specular, s.diffuse, s.saturated)
    info = SessionInfo(res["session"], "cam0", even_layout(), patterns, 16, cam.K, cam.pose,
                       noise=s.noise)
    result, _ = process(info, frames, out_root=None)
    assert set(result.maps) == set(maps)
    for name, arr in result.maps.items():
        got = maps[name]
        assert got.shape == arr.shape, name
        # the files hold the documented fill where the estimator has no estimate (NaN)
        assert np.array_equal(got, fill_unmeasured(name, arr).astype(got.dtype)), name


def test_three_camera_graph(launch, tmp_path):
    out = tmp_path / "maps"
    la = launch(LAUNCH / "multi_camera_sim.yaml", f"output_dir:={out}", "resolution:=96")
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=180)
    assert res["status"] == "complete" and res["frames_received"] == 42
    assert set(res["maps"]) == {"cam0", "cam1", "cam2"}
    poses = set()
    for cam in ("cam0", "cam1", "cam2"):
        maps, side = read_maps(out / res["session"] / cam)
        assert side["complete"] and side["camera"] == cam
        assert side["summary"]["valid_fraction"] > 0.2
        poses.add(tuple(np.round(side["pose"], 6)))
    assert len(poses) == 3


def test_backend_swap_to_opencv_on_a_video_file(launch, tmp_path):
    import cv2
    # An 8-bit lossless video of a simulated session, frames in capture order.
    cam = SimCamera(128, 128)
    sensor = SensorParams(bit_depth=8, black_level=0.0, radiance_scale=8000.0, noise=False)
    patterns = pattern_set("isotropic")
    rig = SimRig("video", "cam0", cam, even_layout(), patterns, 16, {"name": "sphere", "m": 0.25}, sensor)
    video = tmp_path / "session.mkv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10, (128, 128), True)
    for step, (pol, pat) in enumerate((pol, pat) for pol in ("cross", "parallel") for pat in patterns):
        writer.write(np.ascontiguousarray(rig.photograph(step, 0, pat, pol)[..., ::-1]))
    writer.release()
    out = tmp_path / "maps"
    la = launch(LAUNCH / "sim_capture.yaml", f"output_dir:={out}", "resolution:=128",
                "cam0.backend:=opencv", f"cam0.source:={video}", "cam0.radiance_scale:=8000.0",
                "cam0.black_level:=0.0", "cam0.linearity:=linear")  # a linear 8-bit video: said so
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=120)
    assert res["status"] == "complete"
    maps, side = read_maps(out / res["session"] / "cam0")
    assert side["complete"] and side["units"] == "radiance"
    # 8-bit frames of a sphere: the normals still come out right where the maps are valid
    from lightstage.nodes.camera.sim.scenes import make_scene
    truth = make_scene("sphere", cam, m=0.25)
    ok = maps["valid"].astype(bool) & truth.mask
    assert ok.sum() > 0.3 * truth.mask.sum()
    err = np.degrees(np.arccos(np.clip(np.sum(maps["specular_normal"][ok] * truth.normal[ok], -1), -1, 1)))
    assert np.median(err) < 3.0
    # and the video ended when the session did: a second session gets clear errors, not garbage
    again = capture(client, timeout_s=60)
    assert again["status"] == "aborted" and "video file ended" in again["reason"]


def test_depthai_without_a_device_fails_fast_and_clearly(launch, tmp_path):
    from lightstage.nodes.camera.backends import CameraUnavailable, DepthAIBackend
    from lightstage.nodes.camera.spec import SPEC
    t0 = time.monotonic()
    with pytest.raises(CameraUnavailable, match="no Luxonis OAK device found"):
        DepthAIBackend(SPEC.resolve_params({"backend": "depthai"})).open()
    assert time.monotonic() - t0 < 3.0
    la = launch(LAUNCH / "oak_capture.yaml", "light_backend:=sim", f"output_dir:={tmp_path}")
    client = la.wait_ready(60)
    res = capture(client, timeout_s=60)
    assert res["status"] == "aborted" and "no Luxonis OAK device found" in res["reason"]
    nodes = {n["name"]: n for n in client.request("nodes")}
    assert nodes["cam0"]["state"] == "running"  # the node keeps running and keeps saying why
    # ...and says it cannot work: not "graph ready: 4 nodes" with a camera that is ready=True and nothing else
    assert nodes["cam0"]["healthy"] is False and "no Luxonis OAK device found" in nodes["cam0"]["health"]
    assert all(n["healthy"] for name, n in nodes.items() if name != "cam0")
    out = la.output
    assert re.search(r"WARNING \[launch\] launch\.ready: graph ready: 4 nodes.*; not able to work: cam0 \(no "
                     r"Luxonis OAK device found", out), out
    # depthai's own stderr lines come through the node's log, as records
    native = [line for line in out.splitlines() if "[depthai]" in line]
    assert not [line for line in native if not re.match(r"^\d\d:\d\d:\d\d\.\d{3} ", line)], native
    assert re.search(r"WARNING \[cam0\] camera\.native: USB protocol not available.*library=depthai", out), out


def test_auto_start_at_launch(launch, tmp_path):
    out = tmp_path / "maps"
    la = launch(LAUNCH / "sim_capture.yaml", f"output_dir:={out}", "resolution:=64", "auto_start:=true")
    la.wait_ready(60)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(out.glob("*/cam0/maps.json")):
        time.sleep(0.2)
    assert list(out.glob("*/cam0/maps.json")), la.output[-2000:]


def test_opencv_live_source_skips_frames_exposed_before_the_lights_settled():
    """The grab thread's frames carry host times; capture takes the first exposed after the lights settled."""
    import threading
    from collections import deque
    from lightstage.nodes.camera.backends import OpenCVBackend
    from lightstage.nodes.camera.spec import SPEC
    from lightstage.messages.types import LightState
    cam = OpenCVBackend(SPEC.resolve_params({"backend": "opencv", "frame_latency_s": 0.03}))
    cam.kind, cam.live = "index", True
    cam.frames, cam.cond = deque(maxlen=8), threading.Condition()
    settled = 100.0  # the latch plus the session's settle time
    for t, value in ((99.95, 1), (100.02, 2), (100.04, 3), (100.09, 4)):  # grab times
        cam.frames.append((t, np.full((4, 4, 3), value, np.uint8)))
    state = LightState(step=0, steps_total=1, pattern="full", polarization="cross", bit_depth=16, attempt=0,
                       levels=np.zeros(3, np.uint16))
    shot = cam.capture(state, settled)
    # exposure start = grab time - 0.03: 99.92 and 99.99 began before the lights settled, 100.01 after
    assert shot.image[0, 0, 0] == 3 and shot.bit_depth == 8


def test_opencv_image_sequence_in_order(tmp_path):
    import cv2
    from lightstage.nodes.camera.backends import CaptureFailed, OpenCVBackend
    from lightstage.nodes.camera.spec import SPEC
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i:02d}.png"), np.full((4, 5), 1000 * (i + 1), np.uint16))
    cam = OpenCVBackend(SPEC.resolve_params({"backend": "opencv", "source": str(tmp_path / "f*.png")}))
    assert cam.open()["frames"] == 3
    got = [cam.capture(None, 0.0) for _ in range(3)]
    assert [int(s.image[0, 0]) for s in got] == [1000, 2000, 3000] and got[0].bit_depth == 16
    with pytest.raises(CaptureFailed, match="image sequence ended after 3 frames"):
        cam.capture(None, 0.0)


def test_roughness_node_answers_result_while_it_computes_and_reports_progress(launch, tmp_path):
    """The maps are made on the node's worker thread: `result` is answered at once meanwhile, with the stage
    reached (before, the node answered nothing until the maps were written, and `capture --maps` gave up)."""
    la = launch(LAUNCH / "sim_capture.yaml", f"output_dir:={tmp_path / 'maps'}", "resolution:=384",
                "roughness.workers:=1")
    client = la.wait_ready(60)
    res = capture(client, maps=False, timeout_s=120)
    assert res["status"] == "complete"
    stages, latencies = [], []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        t0 = time.monotonic()
        answer = client.command("roughness", "result", {"session": res["session"]}, timeout_s=10)
        latencies.append(time.monotonic() - t0)
        stages += [pr["stage"] for pr in answer["computing"].values()]
        if answer["cameras"]:
            break
        time.sleep(0.02)
    assert answer["cameras"]["cam0"]["complete"], answer
    assert {"estimate", "write"} & set(stages), stages  # seen while computing
    assert max(latencies) < 0.5, latencies  # the whole computation takes seconds at this size


def test_a_camera_that_prepares_longer_than_the_ready_timeout_is_waited_for(launch, tmp_path):
    """At 1024^2 the simulator renders the session for ~6 s; the lights wait only 3 s for a silent camera, but
    this one says every 2 s that it is preparing (before, the session aborted with "not ready within")."""
    la = launch(LAUNCH / "sim_capture.yaml", f"output_dir:={tmp_path / 'maps'}", "resolution:=1024",
                "lights.ready_timeout_s:=3.0")
    client = la.wait_ready(60)
    sid = capture(client, wait=False)["session"]
    deadline = time.monotonic() + 60
    while (res := client.command("lights", "result", {"session": sid}))["status"] == "running" \
            and res["step"] == 0 and time.monotonic() < deadline:
        time.sleep(0.1)  # step 0 is shown once every camera is ready
    assert res["status"] == "running" and res["step"] >= 1, res  # not aborted for readiness
    client.command("lights", "abort")  # the photographs at 1024^2 would take long and prove nothing more
    out = la.output
    assert "camera.progress" in out and "is preparing" in out, out[-3000:]
