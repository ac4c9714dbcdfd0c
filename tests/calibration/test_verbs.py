"""`lightstage calibrate ...` through a real graph: recipes captured by the light controller, recorded,
split off by the recorder, solved into the rig file; and the errors an operator meets."""

import json
import subprocess
import sys

import numpy as np
import pytest

from lightstage.messages.rig import load_rig
from lightstage.nodes.camera.sim.perturb import perturbed_rig
from tests.conftest import ROOT


def cli(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"lightstage {' '.join(map(str, args))} -> {proc.returncode}\n{proc.stderr}")
    return proc


@pytest.fixture
def rigs(tmp_path):
    rig = tmp_path / "rig.yaml"
    cli("calibrate", "init", rig, "--layout", "even:60", "--camera", "cam0", "--size", "640x480",
        "--focal-px", "1600", "--eye", "0,0,1")
    truth = tmp_path / "truth.yaml"
    perturbed_rig(load_rig(rig), seed=2).save(truth)
    return rig, truth


def test_init_writes_a_rig_file_and_refuses_to_overwrite(rigs):
    rig, _ = rigs
    r = load_rig(rig)
    assert r.n == 60 and list(r.cameras) == ["cam0"] and r.cameras["cam0"].intrinsics[0] == 1600
    out = cli("calibrate", "init", rig, check=False)
    assert out.returncode == 2 and "exists" in out.stderr
    big = rig.with_name("big.yaml")
    cli("calibrate", "init", big, "--layout", "even:60", "--radius", "1.5")
    b = load_rig(big)
    assert b.radius == 1.5 and np.allclose(np.linalg.norm(b.positions, axis=1), 1.5)
    assert np.allclose(b.directions, r.directions)


def test_a_camera_position_with_a_negative_coordinate_is_a_value_not_an_option(tmp_path):
    """`--eye -0.34,0.12,0.93` (a camera left of the centre): argparse took the list for an unknown option
    ("expected one argument") and the README had to write `--eye=-0.34,...`."""
    rig = tmp_path / "left.yaml"
    cli("calibrate", "init", rig, "--layout", "even:60", "--camera", "cam1", "--eye", "-0.34,0.12,0.93")
    eye = load_rig(rig).cameras["cam1"].pose_matrix[:3, 3]
    assert np.allclose(eye, [-0.34, 0.12, 0.93])
    from lightstage.tools.cli import build_parser
    args = build_parser().parse_args(["render", "maps", "--direction", "-0.3,-0.2,0.9"])
    assert args.direction == "-0.3,-0.2,0.9"
    with pytest.raises(SystemExit):  # an option that is not one is still refused
        build_parser().parse_args(["render", "maps", "--direction", "--nonsense"])


def test_cameras_through_a_graph(launch, rigs, tmp_path):
    """Five board views captured, recorded, split off and solved: the rig file gets the measured camera."""
    rig, truth = rigs
    la = launch(f"""
        nodes:
          - {{name: lights, type: light_controller, required: true,
             params: {{backend: sim, rig: "{rig}", cameras: [cam0], scene: {{name: fixture}}}}}}
          - {{name: cam0, type: camera,
             params: {{backend: sim, rig: "{rig}", truth: "{truth}", supersample: 2}}}}
          - {{name: recorder, type: recorder, params: {{output_dir: "{tmp_path / 'rec'}"}}}}
        """)
    client = la.wait_ready(60)
    out = cli("calibrate", "cameras", rig, "--graph", client.info["graph_id"], "--views", "5")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["views"] == 5 and res["cameras"]["cam0"]["rms_px"] < 0.3
    got, want = load_rig(rig).cameras["cam0"], load_rig(truth).cameras["cam0"]
    nominal_err = abs(1600 / want.intrinsics[0] - 1)
    assert abs(got.intrinsics[0] / want.intrinsics[0] - 1) < nominal_err / 3  # measured, not nominal
    assert load_rig(rig).calibrations["cameras"]["views"] == 5
    # the recording it solved from is complete, and solving again from it gives the same camera
    again = cli("calibrate", "cameras", rig, "--recording", res["recording"], "-o", tmp_path / "again.yaml")
    assert np.allclose(load_rig(tmp_path / "again.yaml").cameras["cam0"].intrinsics, got.intrinsics)
    assert json.loads(again.stdout)["views"] == 5
    # the recorder goes on in a new file after the split
    status = client.command("recorder", "status")
    assert not status["error"] and status["file"] != res["recording"]


@pytest.mark.parametrize("args, message", [
    (["gains", "{rig}", "--recording", "{missing}"], "calibrate the lights first"),
    (["lights", "{rig}"], "give either --graph"),
    (["lights", "{missing}", "--recording", "x.mcap"], "cannot read the rig file"),
    (["lights", "{rig}", "--recording", "{missing}"], "no such recording"),
])
def test_operator_errors_are_named(rigs, tmp_path, args, message):
    rig, _ = rigs
    args = [a.format(rig=rig, missing=tmp_path / "nope.mcap") for a in args]
    out = cli("calibrate", *args, check=False)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr
    assert "Traceback" not in out.stderr
