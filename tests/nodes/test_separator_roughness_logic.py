"""Separator and roughness logic through MockContext: pairing, mismatches, missing patterns."""

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.messages.types import Frame, SeparatedFrame, SessionEnd, SessionStart
from lightstage.nodes.roughness.__main__ import RoughnessNode
from lightstage.nodes.roughness.spec import SPEC as ROUGH_SPEC
from lightstage.nodes.runtime import MockContext
from lightstage.nodes.separator.__main__ import SeparatorNode
from lightstage.nodes.separator.separate import PairError, separate
from lightstage.nodes.separator.spec import SPEC as SEP_SPEC
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.messages.patterns import compile_program

LAYOUT = even_layout()
CAM = SimCamera(48, 48)


def start(session="s1", patterns=pattern_set("isotropic"), cameras=("cam0",)):
    return SessionStart(pattern_set="isotropic", patterns=list(patterns), polarizations=["cross", "parallel"],
                        cameras=list(cameras), layout=LAYOUT.to_dict(), layout_hash=LAYOUT.hash, bit_depth=16,
                        settle_s=0.0, session=session)


def frame(pattern, pol, img, *, session="s1", step=0, exposure=0.01, camera="cam0"):
    return Frame(camera=camera, pattern=pattern, polarization=pol, step=step, exposure_s=exposure, gain=1.0,
                 black_level=10.0, white_level=1000.0, bit_depth=16, intrinsics=CAM.K.ravel().tolist(),
                 pose=CAM.pose.ravel().tolist(), noise={}, radiance_scale=0.0, backend="test", image=img,
                 session=session)


def test_separate_formula_and_leak_inversion():
    rng = np.random.default_rng(0)
    D = rng.uniform(0.2, 0.5, (8, 8))
    S = rng.uniform(-0.01, 0.1, (8, 8))
    e, d = 0.03, 0.02
    cross = D / 2 + e * S
    par = D / 2 + d * D + S
    scale = 100.0
    c = frame("x", "cross", (cross * scale * 0.01 + 10).astype(np.float32))
    p = frame("x", "parallel", (par * scale * 0.01 + 10).astype(np.float32))
    c.radiance_scale = p.radiance_scale = scale
    sep = separate(c, p, specular_leak=e, diffuse_leak=d)
    assert sep.units == "radiance"
    assert np.allclose(sep.specular, S, atol=1e-5) and np.allclose(sep.diffuse, D, atol=1e-5)
    assert sep.specular.min() < 0, "specular stays signed"


@pytest.mark.parametrize("gain, black", [(1.0, 10.0), (2.0, 10.0), (1.0, 14.0)])
def test_separate_rgb_integer_frames_by_either_path(gain, black):
    """One scale and black level for both frames (their difference taken as integers) or each its own (each made
    linear first): both give S = P - C and D = 2 C of the linear images, and a pixel clipped in any channel of
    either frame is saturated."""
    rng = np.random.default_rng(1)
    c_dn = rng.integers(10, 1000, (16, 12, 3)).astype(np.uint16)
    p_dn = rng.integers(10, 1001, (16, 12, 3)).astype(np.uint16)
    c_dn[2, 3, 1] = 1000  # clipped in one channel of the cross frame
    p_dn[5, 7, 2] = 1000  # and of the parallel one
    c, p = frame("x", "cross", c_dn), frame("x", "parallel", p_dn)
    p.gain, p.black_level = gain, black
    sep = separate(c, p)
    lin_c = (c_dn.astype(np.float64) - 10.0) / 0.01
    lin_p = (p_dn.astype(np.float64) - black) / (0.01 * gain)
    assert sep.specular.dtype == sep.diffuse.dtype == np.float32
    assert np.allclose(sep.specular, lin_p - lin_c, rtol=1e-6, atol=1e-6 * np.abs(lin_p).max())  # float32 rounding
    assert np.allclose(sep.diffuse, 2 * lin_c, rtol=1e-6)
    want = np.zeros((16, 12), np.uint8)
    want[2, 3] = want[5, 7] = 1
    want[(c_dn >= 1000).any(-1) | (p_dn >= 1000).any(-1)] = 1
    assert np.array_equal(sep.saturated, want) and sep.saturated.sum() >= 2


def test_separate_rejects_mismatches_naming_the_frames():
    img = np.zeros((8, 8), np.uint16)
    with pytest.raises(PairError, match=r"cam0/x \(session s1, steps 1 and 8\): cross is \(8, 8\), parallel \(8, 9\)"):
        separate(frame("x", "cross", img, step=1), frame("x", "parallel", np.zeros((8, 9), np.uint16), step=8))
    with pytest.raises(PairError, match="exposure 0.01 s \\(cross\\) differs from 0.02 s"):
        separate(frame("x", "cross", img), frame("x", "parallel", img, exposure=0.02))
    with pytest.raises(PairError, match="cross is from session s1, parallel from s2"):
        separate(frame("x", "cross", img), frame("x", "parallel", img, session="s2"))


def test_separator_node_pairs_and_reports_errors():
    ctx = MockContext(SEP_SPEC, "separator")
    node = SeparatorNode(ctx, SEP_SPEC.resolve_params({"end_grace_s": 0.5}))
    node.on_start()
    img = np.full((8, 8), 500, np.uint16)
    stray = frame("x", "cross", img, session="s0")
    node.on_message("frames", stray, ctx.meta(stray))  # its session may still start: held, not an error yet
    assert ctx.events("error") == [] and node.stats_extra()["early"] == 1
    ctx.advance(10.1)  # start_wait_s: it never did
    assert ctx.events("error") == ["separator.unknown_session"]
    assert "s0" in ctx.logs[-1]["text"] and "no SessionStart within 10 s" in ctx.logs[-1]["text"]
    assert node.stats_extra()["unknown_session"] == 1 and node.stats_extra()["early"] == 0
    node.on_message("session", start(), None)
    node.on_message("frames", frame("x", "cross", img, step=1), None)
    node.on_message("frames", frame("x", "parallel", img + 100, step=8), None)
    out = ctx.of("separated")
    assert len(out) == 1 and out[0].pattern == "x" and np.allclose(out[0].specular, 100 / 0.01)
    assert out[0].units == "dn_per_s" and out[0].noise["dn_per_unit"] == pytest.approx(0.01)
    node.on_message("frames", frame("y", "cross", img, step=2), None)
    node.on_message("frames", frame("y", "parallel", np.zeros((8, 9), np.uint16), step=9), None)
    assert "separator.mismatch" in ctx.events("error") and len(ctx.of("separated")) == 1
    mismatch = next(r for r in ctx.logs if r["event"] == "separator.mismatch")
    assert mismatch["fields"]["steps"] == [2, 9]
    node.on_message("frames", frame("z", "cross", img, step=3), None)
    node.on_message("end", SessionEnd(status="aborted", reason="test", steps_total=14, steps_done=4,
                                      frames_expected=14, frames_received=4, retries=0, session="s1"), None)
    assert "separator.unpaired" not in ctx.events()  # not yet: late frames may still arrive
    ctx.advance(1.0)
    unpaired = [r for r in ctx.logs if r["event"] == "separator.unpaired"]
    assert len(unpaired) == 1 and "cam0/z" in unpaired[0]["text"]
    assert node.stats_extra()["unpaired"] == 1 and node.stats_extra()["errors"] == 1


def test_frames_that_overtake_their_session_start_wait_for_it():
    # A node busy with one session reads the next one's frames before its SessionStart (another
    # publisher, another socket): they are held and used once the start arrives.
    ctx = MockContext(SEP_SPEC, "separator")
    node = SeparatorNode(ctx, SEP_SPEC.resolve_params({}))
    node.on_start()
    img = np.full((8, 8), 500, np.uint16)
    node.on_message("frames", frame("x", "cross", img, session="s2", step=1), None)
    node.on_message("frames", frame("x", "parallel", img + 100, session="s2", step=8), None)
    ctx.advance(5.0)
    assert ctx.of("separated") == []
    node.on_message("session", start("s2"), None)
    (sep,) = ctx.of("separated")
    assert sep.session == "s2" and np.allclose(sep.specular, 100 / 0.01)
    ctx.advance(10.0)  # the hold's timer finds nothing left to report
    assert ctx.events("error") == [] and node.stats_extra()["unknown_session"] == 0


def test_roughness_holds_separated_frames_until_their_session_starts(tmp_path, separated_session):
    ctx = MockContext(ROUGH_SPEC, "roughness")
    node = RoughnessNode(ctx, ROUGH_SPEC.resolve_params({"output_dir": str(tmp_path), "end_grace_s": 1.0}))
    node.on_start()
    for f in separated_session.values():
        node.on_message("separated", f, None)
    assert not ctx.of("maps") and node.stats_extra()["early"] == len(separated_session)
    node.on_message("session", start(), None)
    (maps,) = ctx.of("maps")
    assert maps.complete and maps.session == "s1" and not ctx.events("error")


@pytest.fixture(scope="module")
def separated_session():
    prog = compile_program(LAYOUT, pattern_set("isotropic"), 16)
    sc = make_scene("sphere", CAM, m=0.25)
    D, S = render_patterns(sc, LAYOUT, prog)
    frames = {p: SeparatedFrame(camera="cam0", pattern=p, exposure_s=0.01, units="radiance",
                                intrinsics=CAM.K.ravel().tolist(), pose=CAM.pose.ravel().tolist(), noise={},
                                specular=S[i], diffuse=D[i], saturated=np.zeros((48, 48), np.uint8), session="s1")
              for i, p in enumerate(prog.patterns)}
    return frames


def roughness_node(tmp_path):
    ctx = MockContext(ROUGH_SPEC, "roughness")
    node = RoughnessNode(ctx, ROUGH_SPEC.resolve_params({"output_dir": str(tmp_path), "end_grace_s": 1.0}))
    node.on_start()
    node.on_message("session", start(), None)
    return ctx, node


def test_roughness_node_complete_session(tmp_path, separated_session):
    ctx, node = roughness_node(tmp_path)
    for f in separated_session.values():
        node.on_message("separated", f, None)
    maps = ctx.of("maps")
    assert len(maps) == 1 and maps[0].complete and maps[0].camera == "cam0"
    assert {"specular_normal", "beckmann_m", "confidence"} <= set(maps[0].maps)
    folder = tmp_path / "s1" / "cam0"
    assert (folder / "maps.json").exists() and (folder / "beckmann_m.exr").exists()
    assert (folder / "specular_normal.png").exists()


def test_roughness_node_missing_pattern_gives_labelled_partial_maps(tmp_path, separated_session):
    ctx, node = roughness_node(tmp_path)
    for p, f in separated_session.items():
        if p != "q2":
            node.on_message("separated", f, None)
    assert not ctx.of("maps")
    node.on_message("end", SessionEnd(status="aborted", reason="x", steps_total=14, steps_done=12,
                                      frames_expected=14, frames_received=12, retries=1, session="s1"), None)
    ctx.advance(1.5)
    err = [r for r in ctx.logs if r["event"] == "roughness.missing_patterns"]
    assert len(err) == 1 and err[0]["fields"]["missing"] == ["q2"] and "q2" in err[0]["text"]
    maps = ctx.of("maps")
    assert len(maps) == 1 and not maps[0].complete and maps[0].missing == ["q2"]
    assert "beckmann_m" in maps[0].omitted and "specular_normal" in maps[0].maps
    import json
    side = json.loads((tmp_path / "s1" / "cam0" / "maps.json").read_text())
    assert side["complete"] is False and side["missing_patterns"] == ["q2"] and "beckmann_m" in side["omitted_maps"]


def test_roughness_node_without_full_makes_no_maps(tmp_path, separated_session):
    ctx, node = roughness_node(tmp_path)
    node.on_message("separated", separated_session["x"], None)
    node.on_message("end", SessionEnd(status="aborted", reason="x", steps_total=14, steps_done=2,
                                      frames_expected=14, frames_received=2, retries=0, session="s1"), None)
    ctx.advance(1.5)
    assert "roughness.no_maps" in ctx.events("error") and not ctx.of("maps")


def test_roughness_refuses_at_start_an_exr_compression_its_openexr_cannot_write(tmp_path, monkeypatch):
    from lightstage.nodes.roughness import mapfiles

    # as an OpenEXR older than the compression would be: the binding lacks its constant
    monkeypatch.setitem(mapfiles.EXR_COMPRESSIONS, "zstd", ("NO_SUCH_COMPRESSION", "readers of OpenEXR 3.5 and later"))
    ctx = MockContext(ROUGH_SPEC, "roughness")
    node = RoughnessNode(ctx, ROUGH_SPEC.resolve_params({"output_dir": str(tmp_path), "exr_compression": "zstd"}))
    node.on_start()
    assert ctx.stopped == "bad configuration"
    [log] = [entry for entry in ctx.logs if entry["event"] == "roughness.config"]
    assert log["level"] == "error" and "'zstd' is not in this OpenEXR" in log["text"] and "3.5" in log["text"]


def test_separator_without_its_compiled_pass_says_so_and_separates_with_numpy(monkeypatch):
    from lightstage.nodes.separator import fused

    def broken():
        raise ImportError("numba is not importable here")

    monkeypatch.setattr(fused, "load", broken)
    monkeypatch.setattr(fused, "_kernel", None)
    ctx = MockContext(SEP_SPEC, "separator")
    node = SeparatorNode(ctx, SEP_SPEC.resolve_params({}))
    node.on_start()
    [log] = [entry for entry in ctx.logs if entry["event"] == "separator.kernel"]
    assert log["level"] == "warning" and "numba is not importable here" in log["text"] and "numpy" in log["text"]
    node.on_message("session", start(), None)
    img = np.full((8, 8), 500, np.uint16)
    node.on_message("frames", frame("x", "cross", img, step=1), None)
    node.on_message("frames", frame("x", "parallel", img + 100, step=8), None)
    (sep,) = ctx.of("separated")
    assert np.array_equal(sep.specular, np.full((8, 8), 100 / 0.01, np.float32)) and not ctx.events("error")
