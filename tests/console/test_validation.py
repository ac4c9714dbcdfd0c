"""The console's validation rendering: the maps under a session pattern, against that pattern's photograph."""

from __future__ import annotations

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.console.validation import preview_camera, validate
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut
from lightstage.tools.rendering import truth_maps

LAYOUT = even_layout()


@pytest.fixture(scope="module")
def session():
    """The orange (isotropic) at 128^2: the simulator's photographs, its truth and the estimated maps."""
    prog = compile_program(LAYOUT, SETS["isotropic"], 16)
    scene = make_scene("orange", SimCamera(128, 128))
    D, S = render_patterns(scene, LAYOUT, prog)
    cap = Capture({p: S[i] for i, p in enumerate(prog.patterns)}, {p: D[i] for i, p in enumerate(prog.patterns)},
                  scene.camera.K, scene.camera.pose)
    maps = estimate_maps(cap, prog, get_lut(prog, LAYOUT)).maps
    return scene, prog, D, S, maps


def check(session, maps, pattern="x", width=128):
    scene, prog, D, S, _ = session
    i = prog.index(pattern)
    return validate(maps, D[i], S[i], scene.camera.K, scene.camera.pose, None, LAYOUT.directions,
                    prog.emission[i], width)


def test_preview_camera_maps_preview_pixels_onto_their_full_resolution_pixels():
    K = np.array([[300.0, 0.5, 64.0], [0.0, 310.0, 60.0], [0.0, 0.0, 1.0]])
    for stride in (1, 2, 3):
        Kp = preview_camera(K, 128, 120, stride)
        j = np.array([0.5, 7.5, 20.5])  # preview pixel centres (u' = v')
        full = K @ np.linalg.inv(Kp) @ np.stack([j, j, np.ones(3)])
        assert np.allclose(full[:2], stride * (j - 0.5) + 0.5)


@pytest.mark.parametrize("width", [128, 64])
def test_ground_truth_maps_reproduce_the_simulated_photograph(session, width):
    # the simulator renders the same model from its scene: the truth must reproduce its photograph up to
    # float32 rounding, at full resolution and through the strided preview (which checks the re-scaled camera)
    numbers, images = check(session, truth_maps(session[0]), width=width)
    assert numbers["pixels"] > 0.4 * (width ** 2)
    assert numbers["relative_rmse"] < 1e-3 and abs(numbers["ratio"] - 1) < 1e-3, numbers
    assert images["rendering"].shape == (width, width, 3) == images["difference"].shape


def test_estimated_maps_are_consistent_and_wrong_maps_are_not(session):
    scene, prog, D, S, maps = session
    for pattern in ("x", "full", "q2"):
        good, _ = check(session, maps, pattern)
        # the estimate's own errors (median ~1 deg normals, ~4 % m, ~3 % albedo at this size): a few per cent
        assert good["relative_rmse"] < 0.05, (pattern, good)
    good, _ = check(session, maps)
    rough = dict(maps, beckmann_m=maps["beckmann_m"] * 2.0)
    tilted = dict(maps)
    n = maps["specular_normal"].copy()
    n[..., 0] += 0.2  # ~11 deg towards +x
    tilted["specular_normal"] = tilted["diffuse_normal"] = n / np.linalg.norm(n, axis=-1, keepdims=True)
    dark = dict(maps, diffuse_albedo=maps["diffuse_albedo"] * 0.8)
    for name, wrong in (("roughness x2", rough), ("normals tilted", tilted), ("albedo -20 %", dark)):
        bad, img = check(session, wrong)
        # measured: 0.040, 0.29, 0.18 against 0.0095 for the estimate
        assert bad["relative_rmse"] > 3 * good["relative_rmse"] and bad["relative_rmse"] > 0.03, (name, bad, good)
    assert check(session, dark)[0]["ratio"] < 0.9  # a scale error shows as the ratio


def test_a_photograph_of_another_size_is_refused(session):
    scene, prog, D, S, maps = session
    with pytest.raises(ValueError, match="photograph is 64x64, the maps 128x128"):
        validate(maps, D[0][::2, ::2], S[0][::2, ::2], scene.camera.K, scene.camera.pose, None,
                 LAYOUT.directions, prog.emission[0], 128)


def test_a_console_that_lost_the_validation_pattern_renders_under_the_newest_one_it_has(session):
    """Latest-mode delivery to a console slower than the session loses photographs (a full queue drops the
    newest), the session's last one too: the check then uses the newest of the session it has, and says so; it
    used to show only "no photograph of pattern 'q2' ... reached the console" (seen in the suite on two workers)."""
    import threading

    from lightstage.messages.types import Maps, SeparatedFrame
    from lightstage.nodes.console.__main__ import ConsoleNode

    scene, prog, D, S, maps = session
    node = ConsoleNode.__new__(ConsoleNode)  # the message side and the page side: no server, no launcher
    node.lock, node.frames, node.previews, node.maps, node.map_previews = threading.Lock(), {}, {}, {}, {}
    node.photos, node.state, node.session, node.sphere = {}, {}, {}, []
    node.logs, node.rates, node.nodes, node.error = [], {}, [], ""
    node.params = {"preview_px": 64, "query": "", "validation_pattern": "last"}
    node.nodes_at = float("inf")
    node.lights = {"s1": (LAYOUT.directions, prog, prog.patterns[-1])}
    pose = [float(v) for v in scene.camera.pose.ravel()]

    def photo(pattern, session_id="s1"):
        i = prog.index(pattern)
        return SeparatedFrame(camera="cam0", pattern=pattern, exposure_s=0.05, units="radiance",
                              intrinsics=[float(v) for v in scene.camera.K.ravel()], pose=pose, noise={},
                              specular=S[i].astype(np.float32), diffuse=D[i].astype(np.float32),
                              saturated=np.zeros(S[i].shape, np.uint8), session=session_id)
    result = Maps(camera="cam0", complete=True, missing=[], omitted=[], labels={}, layout_hash=LAYOUT.hash,
                  lut_version="1", output_dir="", maps={k: v for k, v in maps.items()}, session="s1")
    assert prog.patterns[-1] == "q2" and "x" in prog.patterns
    for p in prog.patterns[:-1]:  # every photograph of the session but its last
        node.on_message("topics", photo(p), None)
    node.maps["cam0"] = result
    v = node.snapshot()["maps"]["cam0"]["validation"]
    assert v["status"] == "ok" and v["pattern"] == prog.patterns[-2], v["status"]
    assert v["note"] == "the photograph of q2 did not reach the console"
    assert v["relative_rmse"] < 0.1  # the simulator's own photographs: the estimate's error only
    node.on_message("topics", photo("q2"), None)  # the preferred pattern, once it comes
    v = node.snapshot()["maps"]["cam0"]["validation"]
    assert v["pattern"] == "q2" and v["note"] == ""
    node.photos.clear()
    node.on_message("topics", photo("x", "s0"), None)  # of a session whose start it did not see: not kept
    assert node.photos == {}
    node.lights["s2"] = node.lights["s1"]
    node.on_message("topics", photo("x", "s1"), None)
    node.maps["cam0"] = Maps(**{**result.__dict__, "session": "s2"})  # maps of a session it has no photograph of
    assert node.snapshot()["maps"]["cam0"]["validation"]["status"].startswith("no photograph of this session")
