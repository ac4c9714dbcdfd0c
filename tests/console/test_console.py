"""The operator's console in a real browser (headless Chromium) against a real running graph."""

import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT
from lightstage.tools.console_screenshot import drive, free_port

pytestmark = pytest.mark.slow


def test_console_shows_the_graph_starts_a_session_and_shows_previews_and_maps(launch, tmp_path):
    la = launch(ROOT / "launch" / "sim_capture.yaml", f"output_dir:={tmp_path / 'maps'}", "resolution:=96")
    client = la.wait_ready(60)
    port = free_port()
    log = open(tmp_path / "console.log", "w")
    console = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "console", "--port", str(port)],
                               cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while "console.serving" not in (tmp_path / "console.log").read_text():
            assert console.poll() is None and time.monotonic() < deadline, (tmp_path / "console.log").read_text()
            time.sleep(0.1)
        seen = drive(port, tmp_path / "console.png")
    finally:
        console.terminate()
        console.wait(15)
        log.close()
    assert seen["nodes"] == ["cam0", "lights", "roughness", "separator"]
    assert seen["previews_follow_the_second_session"]
    assert seen["maps"] == ["beckmann_m", "confidence", "diffuse_albedo", "specular_normal"]
    v = seen["validation"]  # the maps rendered under the session's last pattern beside its photograph
    assert v["status"] == "ok" and v["images"] == ["photograph", "rendering", "difference"], v
    assert float(v["rmse"].rstrip(" %")) < 10, v  # the simulated orange: ~1-3 % (estimate and sensor noise)
    assert "complete" in seen["session"] and "step 14/14" in seen["pattern"]
    assert (tmp_path / "console.png").stat().st_size > 10_000  # the screenshot the test saved
    # the page started both sessions through the launcher: the light controller ran them
    for sid in seen["sessions"]:
        assert client.command("lights", "result", {"session": sid})["status"] == "complete"
    assert len(set(seen["sessions"])) == 2


def test_the_camera_preview_follows_a_new_frame_even_at_the_old_frames_address():
    """The preview cache once keyed frames by id(): a new frame allocated where the freed old one was (CPython
    reuses the memory at once) got the old preview. Frames are made and dropped until one lands there."""
    import threading

    import numpy as np

    from lightstage.messages.types import Frame
    from lightstage.nodes.console.__main__ import ConsoleNode

    node = ConsoleNode.__new__(ConsoleNode)  # the page side only: no server, no launcher
    node.lock, node.frames, node.previews, node.maps, node.map_previews = threading.Lock(), {}, {}, {}, {}
    node.photos, node.lights, node.state, node.session, node.sphere = {}, {}, {}, {}, []
    node.logs, node.rates, node.nodes, node.error = [], {}, [], ""
    node.params = {"preview_px": 8, "query": ""}
    node.nodes_at = float("inf")  # never asks the launcher

    def frame(step: int) -> Frame:
        return Frame(session="s1", camera="cam0", pattern="full", polarization="cross", step=step, exposure_s=0.1,
                     gain=1.0, black_level=0.0, white_level=255.0, bit_depth=8, intrinsics=[1.0] * 9,
                     pose=[1.0] * 16, noise={}, radiance_scale=1.0, backend="sim",
                     image=np.full((8, 8), step, np.uint8))

    node.frames["cam0"] = frame(0)
    assert node.snapshot()["cameras"]["cam0"]["step"] == 0
    for step in range(1, 200):
        node.frames["cam0"] = None  # the old frame dropped, as a newer message replaces it
        node.frames["cam0"] = frame(step)
        assert node.snapshot()["cameras"]["cam0"]["step"] == step, f"frame {step} shown as an older one"
