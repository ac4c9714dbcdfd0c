"""The camera node's logic through MockContext, with the real sim backend."""

import time

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import compile_program, pattern_set
from lightstage.messages.types import FrameNotice, LightState, SessionStart
from lightstage.nodes.camera.__main__ import FRAMES_AFTER_NOTICE_S, CameraNode
from lightstage.nodes.camera.spec import SPEC
from lightstage.nodes.runtime import MockContext

LAYOUT = even_layout()
PATTERNS = pattern_set("isotropic")
PROGRAM = compile_program(LAYOUT, PATTERNS)


def sent_frames(ctx):
    """The frames published so far: a step's go out FRAMES_AFTER_NOTICE_S after its notice (or with the next
    message), so the mock clock is moved past that first."""
    ctx.advance(FRAMES_AFTER_NOTICE_S)
    return ctx.of("frames")


def start(session):
    return SessionStart(pattern_set="isotropic", patterns=list(PATTERNS), polarizations=["cross", "parallel"],
                        cameras=["cam0"], layout=LAYOUT.to_dict(), layout_hash=LAYOUT.hash, bit_depth=16,
                        settle_s=0.0, session=session)


def state(session, step, attempt=0):
    pattern = PATTERNS[step % len(PATTERNS)]
    return LightState(step=step, steps_total=2 * len(PATTERNS), pattern=pattern, polarization="cross", bit_depth=16,
                      attempt=attempt, levels=PROGRAM.levels_of(pattern), session=session,
                      capture_ns=time.time_ns())


def test_states_the_lights_have_left_are_skipped_not_photographed():
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    node.on_message("session", start("s1"), None)
    # the camera was busy: the light controller timed out on step 0 and announced it again; both are
    # queued. The first is photographed (the controller moves on with it), the re-announcement is stale.
    node.on_message("state", state("s1", 0, attempt=0), None)
    node.on_message("state", state("s1", 0, attempt=1), None)
    node.on_message("state", state("s1", 1), None)
    frames = sent_frames(ctx)
    assert [(f.session, f.step) for f in frames] == [("s1", 0), ("s1", 1)]
    notices = ctx.of("notices")
    assert [(n.step, n.status) for n in notices] == [(FrameNotice.READY, "ok"), (0, "ok"), (1, "ok")]
    assert ctx.events("warning") == ["camera.stale_state"]
    assert any("step 0 is delivered already" in log["text"] for log in ctx.logs)
    # a new session: a late state of the old one is skipped, the new one's step 0 is photographed
    node.on_message("session", start("s2"), None)
    node.on_message("state", state("s1", 2), None)
    node.on_message("state", state("s2", 0), None)
    assert [(f.session, f.step) for f in sent_frames(ctx)] == [("s1", 0), ("s1", 1), ("s2", 0)]
    assert any("a later session (s2) has started" in log["text"] for log in ctx.logs)
    assert node.stats_extra()["stale_states"] == 2


def test_a_retry_after_a_failed_capture_is_photographed():
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    node.on_message("session", start("s1"), None)
    node.available, node.error = False, "cable pulled"  # the first attempt fails ...
    node.on_message("state", state("s1", 0), None)
    node.available = True  # ... the camera is back for the retry
    node.on_message("state", state("s1", 0, attempt=1), None)
    assert [(n.step, n.status) for n in ctx.of("notices")] == [(FrameNotice.READY, "ok"), (0, "error"), (0, "ok")]
    assert [f.step for f in sent_frames(ctx)] == [0] and node.stale_states == 0


def test_the_camera_answers_each_session_start_ready_or_not_and_why():
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"backend": "depthai"}))
    node.on_start()  # no OAK on this machine: not available
    node.on_message("session", start("s1"), None)
    (answer,) = ctx.of("notices")
    assert answer.step == FrameNotice.READY and answer.status == "error" and answer.session == "s1"
    assert "no Luxonis OAK device found" in answer.detail


def test_a_realtime_sim_camera_delivers_when_a_triggered_sensor_would():
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24, "realtime": True, "exposure_s": 0.08,
                                                "readout_s": 0.02, "exposures": [0.08, 0.04]}))
    node.on_start()
    node.on_message("session", start("s1"), None)
    t0 = time.monotonic()
    node.on_message("state", state("s1", 0), None)
    took = time.monotonic() - t0
    # two brackets exposed one after the other (0.08 + 0.04 s), then the readout (0.02 s); computing a
    # 24 x 24 photograph takes far less, so no frame was late
    assert 0.14 <= took < 0.5, took
    assert [f.exposure_s for f in sent_frames(ctx)] == [0.08, 0.04]
    assert node.stats_extra()["late_frames"] == 0


def test_a_camera_exposes_from_the_settle_time_after_the_latch_not_from_when_the_state_arrives():
    """The lights announce a state as they latch; the LEDs show it settle_s later (the SessionStart says how
    long). A triggered exposure starts then, or at once for a state that arrived later than that."""
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24, "realtime": True, "exposure_s": 0.03,
                                                "readout_s": 0.01}))
    node.on_start()
    node.on_message("session", SessionStart(**{**start("s1").__dict__, "settle_s": 0.06}), None)
    early = state("s1", 0)
    early.capture_ns = time.time_ns() - 10_000_000  # latched 10 ms ago: settled 50 ms from now
    node.on_message("state", early, None)
    late = state("s1", 1)
    late.capture_ns = time.time_ns() - 200_000_000  # it reached the camera long after the LEDs settled
    t0 = time.monotonic()
    node.on_message("state", late, None)
    took_late = time.monotonic() - t0
    first, second = sent_frames(ctx)
    # delivered at the latch + settle + exposure + readout (sleeps are never short; 0.3 s is a loaded machine's
    # slack), and the late one exposure + readout after it arrived, not another settle time
    assert 0.10 <= (first.capture_ns - early.capture_ns) / 1e9 < 0.4
    assert 0.04 <= took_late < 0.04 + 0.3 and (second.capture_ns - late.capture_ns) / 1e9 >= 0.24

    # not realtime the exposure takes no time, but the settle time still passes before the photograph
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    node.on_message("session", SessionStart(**{**start("s1").__dict__, "settle_s": 0.06}), None)
    now = state("s1", 0)
    node.on_message("state", now, None)
    assert 0.06 <= (sent_frames(ctx)[0].capture_ns - now.capture_ns) / 1e9 < 0.06 + 0.3


def test_a_light_state_stamped_on_a_clock_less_certain_than_the_settle_time_is_not_paired():
    """A graph across hosts: the light controller's latch stamp is on another host's clock; when that clock
    is known less well than the settle time, which frame followed the latch cannot be told."""
    from types import SimpleNamespace
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    settled = SessionStart(**{**start("s1").__dict__, "settle_s": 0.005})
    node.on_message("session", settled, None)
    lights = SimpleNamespace(source="lights")
    ctx.clock = lambda source: (250_000, 1_000_000)  # +0.25 ms, known to +-1 ms < 5 ms: paired
    node.on_message("state", state("s1", 0), lights)
    ctx.clock = lambda source: (250_000, 9_000_000)  # +-9 ms > 5 ms
    node.on_message("state", state("s1", 1), lights)
    assert [f.step for f in sent_frames(ctx)] == [0]
    failed = [n for n in ctx.of("notices") if n.status == "error"]
    assert [n.step for n in failed] == [1] and "known only to +-9.000 ms, more than the settle time 5.000 ms" in \
        failed[0].detail


def test_a_photograph_the_wire_cannot_carry_is_counted_and_said_and_the_next_goes_out():
    """The notice goes out before the frames (the lights move on while they travel): a frame that then cannot be
    encoded is not lost silently (counted and logged), and the next step's frame goes out."""
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    node.on_message("session", start("s1"), None)
    capture = node.backend.capture

    def float64_photograph(*args, **kwargs):
        shot = capture(*args, **kwargs)
        shot.image = shot.image.astype(np.float64)  # not a wire dtype
        return shot

    node.backend.capture = float64_photograph
    node.on_message("state", state("s1", 0), None)
    node.backend.capture = capture
    node.on_message("state", state("s1", 1), None)
    assert [f.step for f in sent_frames(ctx)] == [1]
    assert [(n.step, n.status) for n in ctx.of("notices")] == [(FrameNotice.READY, "ok"), (0, "ok"), (1, "ok")]
    (err,) = [log for log in ctx.logs if log["event"] == "camera.frame_not_sent"]
    assert "step 0 (" in err["text"] and "image: dtype <f8 not allowed" in err["text"], err["text"]
    assert node.stats_extra()["frames_not_sent"] == 1 and node.stats_extra()["frames_sent"] == 1


def test_a_steps_frames_follow_its_notice_when_the_next_state_comes_or_soon_after():
    """The notice first (the lights move on), the frames once the next state arrived or FRAMES_AFTER_NOTICE_S
    later: never after a later step's notice, and the notice's frame_seq is the seq its frame then gets."""
    ctx = MockContext(SPEC, "cam0")
    node = CameraNode(ctx, SPEC.resolve_params({"width": 24, "height": 24}))
    node.on_start()
    node.on_message("session", start("s1"), None)

    def sent():
        return [(port, m.step) for port, m in ctx.published if port in ("frames", "notices")]

    node.on_message("state", state("s1", 0), None)
    assert sent() == [("notices", FrameNotice.READY), ("notices", 0)]
    node.on_message("state", state("s1", 1), None)  # the lights moved on: step 0's frame goes before anything else
    assert sent() == [("notices", FrameNotice.READY), ("notices", 0), ("frames", 0), ("notices", 1)]
    ctx.advance(FRAMES_AFTER_NOTICE_S * 0.9)
    assert sent()[-1] == ("notices", 1)
    ctx.advance(FRAMES_AFTER_NOTICE_S * 0.2)  # no next state (the session's last step): the timer sends it
    assert sent()[-1] == ("frames", 1)
    notices = [n for n in ctx.of("notices") if n.step >= 0]
    assert [n.frame_seq for n in notices] == [0, 1] and node.stats_extra()["frames_sent"] == 2
