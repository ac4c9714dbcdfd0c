"""Exposure sets (HDR): the merge's arithmetic and noise, automatic exposures, and a scene no single exposure holds."""

import time

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.messages.types import Frame, LightState, SessionStart
from lightstage.nodes.camera.__main__ import FRAMES_AFTER_NOTICE_S, CameraNode
from lightstage.nodes.camera.exposure import next_exposure
from lightstage.nodes.camera.sim.scenes import SimCamera, make_scene
from lightstage.nodes.camera.spec import SPEC as CAMERA
from lightstage.nodes.roughness.pipeline import SessionInfo, process
from lightstage.nodes.runtime import MockContext
from lightstage.nodes.separator.hdr import merge_brackets
from lightstage.nodes.separator.separate import separate_sets

LAYOUT = even_layout()
PATTERNS = pattern_set("isotropic")


def frame(img, exposure, *, white=4095.0, black=16.0, noise=None, bracket=0, brackets=1):
    return Frame(camera="c", pattern="full", polarization="cross", step=0, exposure_s=exposure, gain=1.0,
                 black_level=black, white_level=white, bit_depth=12, intrinsics=[], pose=[], noise=noise or {},
                 radiance_scale=0.0, backend="t", image=img, session="s", bracket=bracket, brackets=brackets)


def test_merge_recovers_the_linear_image_and_marks_what_every_bracket_clipped():
    x = np.geomspace(10, 1e7, 64).reshape(8, 8)  # DN/s spanning 10^6
    times = (1e-2, 2.5e-3, 6.25e-4)
    # an ideal sensor (no rounding): the merge must give x back wherever one bracket did not clip
    frames = [frame(np.minimum(x * t + 16, 4095).astype(np.float32), t, bracket=i, brackets=3)
              for i, t in enumerate(times)]
    m = merge_brackets(frames)
    clipped_everywhere = x * times[-1] + 16 >= 4095
    assert clipped_everywhere.any() and not clipped_everywhere.all()
    assert np.array_equal(m.saturated, clipped_everywhere)
    assert np.allclose(m.image[~clipped_everywhere], x[~clipped_everywhere], rtol=1e-5)
    # the effective DN per unit: the exposures that did not clip there
    expect = sum(np.where(x * t + 16 < 4095, t, 0.0) for t in times)
    assert np.allclose(m.scale, expect)


def test_merge_weights_are_noise_optimal():
    rng = np.random.default_rng(3)
    x = np.full((400, 400), 2e4)  # DN/s
    e, r = 2.0, 3.0
    times = (0.1, 0.02)
    frames = []
    for i, t in enumerate(times):
        signal = x * t
        img = signal + rng.standard_normal(x.shape) * np.sqrt(signal / e + r * r) + 16
        frames.append(frame(np.clip(np.rint(img), 0, 1e9).astype(np.float32), t, white=1e9,
                            noise={"e_per_dn": e, "read_noise_dn": r}, bracket=i, brackets=2))
    merged = merge_brackets(frames).image
    singles = [(f.image - 16) / t for f, t in zip(frames, times)]
    var_merged = merged.var()
    best_single = min(s.var() for s in singles)
    theory = 1 / sum(1 / ((x[0, 0] * t / e + r * r) / t ** 2) for t in times)
    assert var_merged < best_single and var_merged == pytest.approx(theory, rel=0.05)


def test_next_exposure_shortens_for_highlights_then_lengthens_for_the_dark():
    bright = np.full((4, 4), 4000, np.uint16)
    kw = dict(black=16.0, white=4095.0, e_per_dn=2.0, read_noise_dn=1.0, ratio=4.0, max_brackets=4)
    assert next_exposure([(0.01, bright)], **kw) == pytest.approx(0.0025)
    fine = np.full((4, 4), 2000, np.uint16)
    assert next_exposure([(0.01, bright), (0.0025, fine)], **kw) is None  # the dark part (2000 DN) is fine
    dim = np.full((4, 4), 26, np.uint16)  # 10 DN above black: SNR < 10
    assert next_exposure([(0.01, dim)], **kw) == pytest.approx(0.04)
    assert next_exposure([(0.01, bright)] * 4, **kw) is None  # at most max_brackets


def camera(ctx_params, scene):
    ctx = MockContext(CAMERA, "cam0", roundtrip=False)
    params = CAMERA.resolve_params({"width": 128, "height": 128, "bit_depth": 12, "black_level": 16.0,
                                    "e_per_dn": 2.0, "read_noise_dn": 1.5, "exposure_s": 0.004, **ctx_params})
    node = CameraNode(ctx, params)
    node.on_start()
    start = SessionStart(pattern_set="isotropic", patterns=list(PATTERNS), polarizations=["cross", "parallel"],
                         cameras=["cam0"], layout=LAYOUT.to_dict(), layout_hash=LAYOUT.hash, bit_depth=16,
                         settle_s=0.0, scene=scene, session="hdr")
    node.on_message("session", start, None)
    from lightstage.messages.patterns import compile_program
    prog = compile_program(LAYOUT, PATTERNS, 16)
    steps = [(pol, pat) for pol in ("cross", "parallel") for pat in PATTERNS]
    for step, (pol, pat) in enumerate(steps):
        node.on_message("state", LightState(step=step, steps_total=len(steps), pattern=pat, polarization=pol,
                                            bit_depth=16, attempt=0, levels=prog.levels_of(pat), session="hdr",
                                            capture_ns=time.time_ns()), None)
    ctx.advance(FRAMES_AFTER_NOTICE_S)  # a step's frames go out that long after its notice
    return ctx.of("frames")


def maps_of(frames):
    sets = {}
    for f in frames:
        sets.setdefault((f.pattern, f.polarization), []).append(f)
    seps = {p: separate_sets(sets[(p, "cross")], sets[(p, "parallel")]) for p in PATTERNS}
    cam = SimCamera(128, 128)
    info = SessionInfo("hdr", "cam0", LAYOUT, PATTERNS, 16, cam.K, cam.pose, noise=seps["full"].noise)
    return process(info, {p: s for p, s in seps.items()}, out_root=None)[0]


@pytest.mark.parametrize("noise", [False, True])
def test_one_exposure_loses_the_highlights_and_an_automatic_set_recovers_them(noise):
    """The hdr scene (chrome beside velvet, ~10^4 : 1 within one photograph) on a 12-bit sensor exposed for the
    dark sphere. Noise-free (12-bit rounding only) the recovered pixels meet the accuracy table's noise-free
    targets; with the sensor's shot and read noise (2 e-/DN, 1.5 DN: about 1.5 % per photograph where the
    shortest bracket holds the highlights) they meet its noise row (m <= 10 %), normals 0.52 deg measured."""
    scene = {"name": "hdr"}
    truth = make_scene("hdr", SimCamera(128, 128))
    one = camera({"noise": noise}, scene)
    assert {f.brackets for f in one} == {1}
    auto = camera({"auto_exposure": True, "max_brackets": 6, "noise": noise}, scene)
    # the chrome's LED reflections need shorter exposures (2 measured: a physical chrome, F <= 1, since its
    # Fresnel curve follows its rho_s; with glass's curve scaled to 0.9 it reflected up to 20x more and took 4)
    assert max(f.brackets for f in auto) >= 2, "the chrome's LED reflections need shorter exposures"
    m1, mh = maps_of(one).maps, maps_of(auto).maps
    bright = truth.segment == 0
    lost = bright & ((m1["flags"] & 1) > 0)  # saturated with one exposure
    assert lost.sum() > 0.2 * bright.sum(), "the single exposure must clip much of the chrome sphere"
    recovered = lost & mh["valid"].astype(bool)
    # what stays invalid does for reasons of its own (the limb is grazing; see the flags), not saturation
    assert recovered.sum() > 0.6 * lost.sum() and not (mh["flags"][lost] & 1).any()
    n, gt = mh["specular_normal"][recovered].astype(float), truth.normal[recovered]
    normal_err = np.degrees(np.arctan2(np.linalg.norm(np.cross(n, gt), axis=-1), np.sum(n * gt, -1)))
    m_err = np.abs(mh["beckmann_m"][recovered] / truth.m1[recovered] - 1)
    if not noise:  # the accuracy table's targets for m in [0.1, 0.3]: 0.5 deg, 5 %
        assert np.median(normal_err) <= 0.5 and np.median(m_err) <= 0.05, (np.median(normal_err), np.median(m_err))
    else:  # its noise row: m within 10 %; normals bounded by what 1.5 % noise allows
        assert np.median(m_err) <= 0.10 and np.median(normal_err) <= 1.0, (np.median(normal_err), np.median(m_err))


HDR_GRAPH = """\
include:
  - file: {launch}/sim_capture.yaml
    args: {{output_dir: "{out}", resolution: 64, scene: hdr}}
nodes:
  - name: recorder
    type: recorder
    params: {{output_dir: "{rec}", name: hdr}}
"""


def test_an_hdr_session_records_every_bracket_and_replays_to_the_same_maps(launch, tmp_path):
    from lightstage.nodes.roughness.mapfiles import read_maps
    from lightstage.messages.recording import open_recording
    from tests.conftest import ROOT
    from lightstage.tools.verbs.capture import capture
    text = HDR_GRAPH.format(launch=ROOT / "launch", out=tmp_path / "live", rec=tmp_path / "rec")
    la = launch(text, "cam0.auto_exposure:=true", "cam0.bit_depth:=12", "cam0.black_level:=16.0",
                "cam0.exposure_s:=0.004", "cam0.max_brackets:=6")
    client = la.wait_ready(60)
    res = capture(client, maps=True, timeout_s=120)
    assert res["status"] == "complete" and res["frames_received"] == 14
    assert la.stop()[0] == 0
    frames = [m for m in open_recording(tmp_path / "rec" / "hdr.mcap").messages() if m.topic == "cam0/frames"]
    assert len(frames) > 40, "every bracket of every light state is in the recording"
    replay = launch(ROOT / "launch" / "replay.yaml", f"bag:={tmp_path / 'rec' / 'hdr.mcap'}",
                    f"output_dir:={tmp_path / 'replayed'}")
    assert replay.wait(120) == 0, replay.output[-3000:]
    live, side = read_maps(tmp_path / "live" / res["session"] / "cam0")
    again, _ = read_maps(tmp_path / "replayed" / res["session"] / "cam0")
    assert side["photometry"]["hdr"] and set(live) == set(again)
    for name in live:
        assert np.array_equal(live[name], again[name], equal_nan=True), name
