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
    assert seen["previews_changed"]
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
