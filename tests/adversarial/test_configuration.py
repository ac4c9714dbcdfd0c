"""Bad manifests and launch files through the real CLI: each refused with the field named, no traceback, no maps."""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from tests.adversarial.registry import add, case
from tests.conftest import ROOT
from tests.offline.test_offline import sim_folder


#: The address space a refusal of a hostile manifest may take: composing a 5-million-value list took 1.9 GB
#: (a MemoryError here); the refusal takes ~60 MB of memory, most of it the interpreter and numpy.
REFUSAL_ADDRESS_SPACE = 1 << 30


def cli(*args, timeout=60, address_space=None):
    def limit():
        if address_space:
            resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))
    return subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=limit)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    d = tmp_path_factory.mktemp("pristine") / "c"
    sim_folder(d, scene="sphere", size=32)
    return d


@pytest.fixture
def folder(pristine, tmp_path):
    d = tmp_path / "c"
    shutil.copytree(pristine, d)
    return d


def edit(folder, fn):
    # libyaml's loader and dumper: the pure-Python ones took 20 s over the 10 MB session id
    m = yaml.load((folder / "manifest.yaml").read_text(), Loader=yaml.CSafeLoader)
    fn(m)
    (folder / "manifest.yaml").write_text(yaml.dump(m, Dumper=yaml.CSafeDumper, sort_keys=False))


def text_edit(folder, fn):
    p = folder / "manifest.yaml"
    p.write_text(fn(p.read_text()))


def nested(depth):
    v = 1
    for _ in range(depth):
        v = [v]
    return v


BOMB = "{a: &a [x, x, x, x, x, x, x, x, x], b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a], " \
       "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b], d: [*c, *c, *c, *c, *c, *c, *c, *c, *c]}"

#: id -> (input, edit(folder), message the refusal must contain)
MANIFESTS = {
    "nan_exposure": ("`defaults.exposure_s: .nan`",
                     lambda f: text_edit(f, lambda t: t.replace("exposure_s: 0.05", "exposure_s: .nan", 1)),
                     "exposure_s: must be finite, got nan"),
    "inf_exposure_in_a_frame": ("`frames[0].exposure_s: .inf`",
                                lambda f: edit(f, lambda m: m["frames"][0].update(exposure_s=float("inf"))),
                                "frames[0].exposure_s: must be finite, got inf"),
    "all_exposures_zero": ("every `exposure_s: 0`",
                           lambda f: edit(f, lambda m: [fr.update(exposure_s=0) for fr in m["frames"]]),
                           "frames[0].exposure_s: must be > 0.0, got 0.0"),
    "negative_gain": ("`gain: -1` in a frame", lambda f: edit(f, lambda m: m["frames"][3].update(gain=-1)),
                      "frames[3].gain: must be > 0.0, got -1.0"),
    "zero_gain": ("`gain: 0` in a frame", lambda f: edit(f, lambda m: m["frames"][0].update(gain=0)),
                  "frames[0].gain: must be > 0.0, got 0.0"),
    "nan_intrinsics": ("`intrinsics: [.nan, ...]`",
                       lambda f: edit(f, lambda m: m["camera_model"]["intrinsics"].__setitem__(0, float("nan"))),
                       "camera_model.intrinsics: must be finite"),
    "zero_pose": ("`pose:` sixteen zeros", lambda f: edit(f, lambda m: m["camera_model"].update(pose=[0.0] * 16)),
                  "camera_model.pose: not a rigid world-from-camera transform"),
    "black_above_white": ("`black_level: 1000`, `white_level: 500`",
                          lambda f: edit(f, lambda m: [fr.update(black_level=1000, white_level=500)
                                                       for fr in m["frames"]]),
                          "black_level 1000 is not below white_level 500"),
    "white_level_nan": ("`white_level: .nan` (would disable saturation masking)",
                        lambda f: edit(f, lambda m: m["frames"][0].update(white_level=float("nan"))),
                        "frames[0].white_level: must be finite, got nan"),
    "white_level_above_the_dtype": ("`white_level: 70000` for 16-bit images",
                                    lambda f: edit(f, lambda m: m["frames"][0].update(white_level=70000)),
                                    "white_level 70000 is above what a uint16 image can hold (65535)"),
    "duplicate_key": ("`session:` given twice",
                      lambda f: text_edit(f, lambda t: t.replace("session: offline", "session: offline\nsession: b")),
                      "duplicate key 'session' (first at line"),
    "unknown_key_misspelt": ("`calibraton: {}` (a typo)", lambda f: edit(f, lambda m: m.update(calibraton={})),
                             "unknown key 'calibraton' (did you mean 'calibration'?)"),
    "unknown_key_in_a_frame": ("`exposure: 0.05` in a frame",
                               lambda f: edit(f, lambda m: m["frames"][2].update(exposure=0.05)),
                               "frames[2]: unknown key 'exposure' (did you mean 'exposure_s'?)"),
    "radiance_scale_a_list": ("`radiance_scale: [1]`",
                              lambda f: edit(f, lambda m: m["camera_model"].update(radiance_scale=[1])),
                              "camera_model.radiance_scale: must be float, got list [1]"),
    "noise_null": ("`noise: {read_noise_dn: null}`",
                   lambda f: edit(f, lambda m: m["camera_model"].update(noise={"read_noise_dn": None})),
                   "camera_model.noise.read_noise_dn: must be float, got NoneType None"),
    "defaults_none": ("`defaults: none` (a string)", lambda f: edit(f, lambda m: m.update(defaults="none")),
                      "defaults: must be a mapping, got a value"),
    "defaults_null": ("`defaults: null`", lambda f: edit(f, lambda m: m.update(defaults=None)),
                      "defaults: must be a mapping, got null"),
    "deep_nesting": ("`scene:` nested 200 lists deep", lambda f: edit(f, lambda m: m.update(scene={"x": nested(200)})),
                     "nested deeper than 32 levels"),
    "alias_bomb_in_scene": ("a YAML alias bomb under `scene:` (9^4 expansion)",
                            lambda f: text_edit(f, lambda t: t.replace("scene:\n  name: sphere", "scene: " + BOMB)),
                            "YAML anchors and aliases are not allowed"),
    "alias_bomb_in_calibration": ("a YAML alias bomb under `calibration:`",
                                  lambda f: text_edit(f, lambda t: t.replace("calibration: {}", "calibration: " + BOMB)),
                                  "YAML anchors and aliases are not allowed"),
    "python_tag": ("`scene: !!python/object/apply:os.system [...]`",
                   lambda f: text_edit(f, lambda t: t.replace("scene:\n  name: sphere",
                                                              "scene: !!python/object/apply:os.system ['true']")),
                   "tag 'tag:yaml.org,2002:python/object/apply:os.system' is not allowed"),
    "five_million_values": ("`scene:` a flow list of 5 million values (10 MB)",
                            lambda f: text_edit(f, lambda t: t.replace("scene:\n  name: sphere",
                                                                       "scene: [" + "1," * 5_000_000 + "1]")),
                            "more than 200000 values"),  # refused as the parser streams (it took 45 s, 1.9 GB)
    "session_of_10_mb": ("a session id of 10 MB", lambda f: edit(f, lambda m: m.update(session="s" * (10 << 20))),
                         "session: session id 'sss"),
    "garbage_exr": ("a frame file that is an `.exr` of random bytes",
                    lambda f: (f.joinpath("x_cross.exr").write_bytes(os.urandom(4096)),
                               edit(f, lambda m: m["frames"][1].update(file="x_cross.exr"))),
                    "x_cross.exr: not a readable EXR image"),
    "mixed_bit_depth": ("one 8-bit photograph among 16-bit ones",
                        lambda f: __import__("cv2").imwrite(str(f / "x_cross.png"), np.full((32, 32, 3), 9, np.uint8)),
                        "every photograph of a session must have the same bit depth"),
    "frame_file_is_a_fifo": ("a frame file that is a FIFO (would block a reader forever)",
                             lambda f: ((f / "x_cross.png").unlink(), os.mkfifo(f / "x_cross.png")),
                             "x_cross.png: not a regular file"),
    "session_escapes_the_output_folder": ("`session: ../../x`", lambda f: edit(f, lambda m: m.update(session="../../x")),
                                          "session id '../../x' is not allowed"),
    "camera_escapes_the_output_folder": ("`camera: ..`", lambda f: edit(f, lambda m: m.update(camera="..")),
                                         "camera: camera '..' cannot name a folder"),
    "frame_file_outside_the_folder": ("`file: ../../etc/passwd`",
                                      lambda f: edit(f, lambda m: m["frames"][0].update(file="../../etc/passwd")),
                                      "frame files live in the capture folder"),
}
PATH_CASES = {"session_escapes_the_output_folder", "camera_escapes_the_output_folder", "frame_file_outside_the_folder"}
for _id, (_input, _, _msg) in MANIFESTS.items():
    add(f"manifest_{_id}", "paths" if _id in PATH_CASES else "configuration", f"`lightstage process` with {_input}",
        f"exit 2: \"…{_msg}…\"; no maps written; within 1 GiB of address space")


@pytest.mark.parametrize("cid", list(MANIFESTS))
def test_manifest(cid, folder, tmp_path):
    _, mutate, message = MANIFESTS[cid]
    mutate(folder)
    out = tmp_path / "maps"
    proc = cli("process", str(folder), "--out", str(out), timeout=60, address_space=REFUSAL_ADDRESS_SPACE)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert message in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert "manifest.yaml:" in proc.stderr, "the error names the file (and line)"
    assert not out.exists() or not any(out.rglob("*.exr")), "nothing written"
    assert not (tmp_path.parent / "x").exists()


GRAPH = """\
nodes:
  - name: src
    type: {type}
    params: {params}
  - name: sink
    type: counting_sink
    remap: {{frames: /src/frames}}
"""
LAUNCHES = {
    "type_runtime": ("a node of `type: runtime` (the runtime package, no node)", {"type": "runtime", "params": "{}"},
                     "unknown node type 'runtime'"),
    "python_tag": ("`params: {count: !!python/object/apply:os.system [true]}`",
                   {"type": "synthetic_source", "params": "{count: !!python/object/apply:os.system ['true']}"},
                   "is not allowed (plain YAML values only)"),
    "alias_bomb_in_params": ("a YAML alias bomb in a node's `params`",
                             {"type": "synthetic_source", "params": "{x: " + BOMB + "}"},
                             "YAML anchors and aliases are not allowed"),
    "nan_parameter": ("`rate_hz: .nan`", {"type": "synthetic_source", "params": "{rate_hz: .nan}"},
                      "parameter 'rate_hz' must hold finite numbers"),
}
for _id, (_input, _, _msg) in LAUNCHES.items():
    add(f"launch_{_id}", "configuration", f"`lightstage launch FILE --check` with {_input}",
        f"exit 2: \"…{_msg}…\" with file and line")


@pytest.mark.parametrize("cid", list(LAUNCHES))
def test_launch_file(cid, tmp_path, run_dir):
    _, fill, message = LAUNCHES[cid]
    path = tmp_path / "g.yaml"
    path.write_text(GRAPH.format(**fill))
    proc = cli("launch", str(path), "--check", timeout=30)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert f"{path}:" in proc.stderr and "Traceback" not in proc.stderr


@case("configuration", "`lightstage launch sim_capture cam0.eye:=[.nan,0,4] --check` (NaN inside a list parameter)",
      "exit 2: \"…parameter 'eye' must hold finite numbers…\"")
def test_launch_nan_inside_a_list_override(run_dir):
    proc = cli("launch", "sim_capture", "cam0.eye:=[.nan,0,4]", "--check", timeout=30)
    assert proc.returncode == 2 and "parameter 'eye' must hold finite numbers" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


@case("configuration", "`lightstage launch sim_capture 'x:=&a [*a]'` (an alias on the command line)",
      "exit 2: \"…cannot read value of 'x'…anchors and aliases are not allowed\"")
def test_launch_alias_on_the_command_line(run_dir):
    proc = cli("launch", "sim_capture", "x:=&a [1, *a]", "--check", timeout=30)
    assert proc.returncode == 2 and "anchors and aliases are not allowed" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
