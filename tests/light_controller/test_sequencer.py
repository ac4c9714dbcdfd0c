"""The light controller's session logic through MockContext (sim lights): the cameras' handshake."""

import time

import pytest

from lightstage.messages.types import FrameNotice
from lightstage.nodes.light_controller.__main__ import LightController
from lightstage.nodes.light_controller.spec import SPEC
from lightstage.nodes.runtime import CommandError, MockContext


def controller(**params):
    ctx = MockContext(SPEC, "lights")
    node = LightController(ctx, SPEC.resolve_params({"cameras": ["cam0", "cam1"], **params}))
    node.on_start()
    return ctx, node


def notice(camera, session, step, status="ok", detail=""):
    return FrameNotice(camera=camera, step=step, pattern="", polarization="", status=status, detail=detail,
                       frame_seq=-1, session=session, capture_ns=time.time_ns())


def test_the_lights_stay_dark_until_every_camera_is_ready():
    ctx, node = controller(frame_timeout_s=1.0)
    sid = node.start_session()
    ctx.advance(30.0)  # a camera preparing for longer than the frame timeout is no failure
    assert ctx.of("state") == [] and not node.backend.lit
    node.on_message("notices", notice("cam0", sid, FrameNotice.READY), None)
    assert ctx.of("state") == []  # cam1 is not ready yet
    node.on_message("notices", notice("cam1", sid, FrameNotice.READY), None)
    ctx.advance(0.0)
    (first,) = ctx.of("state")
    assert first.step == 0 and first.attempt == 0 and node.backend.lit
    for cam in ("cam0", "cam1"):
        node.on_message("notices", notice(cam, sid, 0), None)
    ctx.advance(0.0)
    assert [s.step for s in ctx.of("state")] == [0, 1] and node.session.retries == 0


def test_a_camera_that_cannot_take_the_session_aborts_it_at_once_saying_why():
    ctx, node = controller()
    sid = node.start_session()
    node.on_message("notices", notice("cam0", sid, FrameNotice.READY), None)
    node.on_message("notices", notice("cam1", sid, FrameNotice.READY, "error", "no Luxonis OAK device found"), None)
    (end,) = ctx.of("end")
    assert end.status == "aborted" and end.steps_done == 0
    assert end.reason == "camera cam1 cannot take the session: no Luxonis OAK device found"
    assert ctx.of("state") == [] and node.session is None


def test_a_camera_that_never_answers_aborts_the_session_after_the_ready_timeout():
    ctx, node = controller(ready_timeout_s=5.0)
    sid = node.start_session()
    node.on_message("notices", notice("cam1", sid, FrameNotice.READY), None)
    ctx.advance(4.9)
    assert node.session is not None
    ctx.advance(0.2)
    (end,) = ctx.of("end")
    assert end.status == "aborted" and "camera cam0 not ready for the session within 5.0 s" in end.reason
    assert node.on_command("result", {"session": sid})["status"] == "aborted"


def test_ready_timeout_zero_lights_at_once_for_cameras_without_the_handshake():
    ctx, node = controller(ready_timeout_s=0.0)
    node.start_session()
    ctx.advance(0.0)
    assert [s.step for s in ctx.of("state")] == [0]


def test_shutdown_of_lights_that_never_opened_reports_no_second_error(tmp_path):
    """A serial port that is not there: one error when it fails to open, none at shutdown for the lights-off
    that cannot matter (it used to log "could not turn the lights off" as an ERROR)."""
    ctx, node = controller(backend="serial", serial_port=str(tmp_path / "no-such-port"))
    assert not node.device_ok
    node.on_stop()
    errors = [entry for entry in ctx.logs if entry["level"] == "error"]
    assert len(errors) == 1 and errors[0]["event"] == "lights.device", errors
    assert any(entry["event"] == "lights.off" and "never opened" in entry["text"] for entry in ctx.logs)


def test_a_camera_gone_for_good_refuses_sessions_until_it_starts_again():
    """PeerGone of a camera: the running session ends at once, a new one is refused naming it; the same camera
    restarted (its host lost, then joined again: PeerRestarted) takes sessions again. A gone node that does not
    take part in sessions changes nothing."""
    ctx, node = controller()
    session_topic = ctx.topic("session")
    node.on_peer_gone("console", "exit code 0", [])
    sid = node.start_session()
    node.on_peer_gone("cam1", "signal SIGKILL", [session_topic, "lights/state"])
    (end,) = ctx.of("end")
    assert end.session == sid and end.status == "aborted"
    assert end.reason == "node cam1 ended mid-session (signal SIGKILL) and is not restarted"
    with pytest.raises(CommandError, match=r"camera cam1 \(signal SIGKILL\) ended and is not restarted"):
        node.start_session()
    node.on_peer_restarted("cam1", "its host compute's launcher was restarted", [session_topic])
    assert node.start_session() and node.session is not None


def test_the_controller_stays_awake_around_when_a_steps_notices_are_due():
    """``spin_s``: a step's notices are expected as long after its latch as the last step's last one came; the
    node polls without sleeping from spin_s before that to spin_s after, and not for a session's first step
    (nothing to go by), nor once the step's notices came, nor after the session's end, nor with spin_s 0."""
    ctx, node = controller(spin_s=0.001)
    sid = node.start_session()
    for cam in ("cam0", "cam1"):
        node.on_message("notices", notice(cam, sid, FrameNotice.READY), None)
    ctx.advance(0.0)
    assert [s.step for s in ctx.of("state")] == [0]
    ctx.advance(0.12)
    assert ctx.awake_until == 0.0  # step 0: no estimate
    node.on_message("notices", notice("cam0", sid, 0), None)
    ctx.advance(0.0005)
    node.on_message("notices", notice("cam1", sid, 0), None)  # the last notice, 0.1205 s after the latch
    latch1 = ctx.monotonic()
    assert [s.step for s in ctx.of("state")] == [0, 1] and ctx.awake_until == 0.0
    ctx.advance(0.1195 - 1e-6)
    assert ctx.awake_until == 0.0  # asleep until spin_s before the notices are due
    ctx.advance(2e-6)
    assert ctx.awake_until == pytest.approx(latch1 + 0.1205 + 0.001)
    for cam in ("cam0", "cam1"):
        node.on_message("notices", notice(cam, sid, 1), None)
    assert [s.step for s in ctx.of("state")] == [0, 1, 2] and ctx.awake_until == 0.0  # they came: asleep again
    node.on_command("abort", {})
    ctx.advance(1.0)
    assert ctx.of("end") and ctx.awake_until == 0.0

    ctx, node = controller(spin_s=0.0)
    sid = node.start_session()
    for cam in ("cam0", "cam1"):
        node.on_message("notices", notice(cam, sid, FrameNotice.READY), None)
    for step in (0, 1):
        ctx.advance(0.12)
        for cam in ("cam0", "cam1"):
            node.on_message("notices", notice(cam, sid, step), None)
    ctx.advance(0.2)
    assert len(ctx.of("state")) == 3 and ctx.awake_until == 0.0
