"""The session sequencer as a pure machine: every event in every state, then random walks.

The table lists what each (state, event) pair must do; every pair that is not
listed must do nothing at all (no action, same state, same deadline). So the
whole product of states and events is checked, the fault paths included.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from lightstage.nodes.light_controller import sequencer as sq
from lightstage.nodes.runtime.machine import Log, Tick
from lightstage.nodes.runtime.node import LEVELS

STEPS = (("cross", "full"), ("parallel", "full"))  # two steps: one to advance from, one to finish on
CAMS = ("cam0", "cam1")
TIMING = sq.Timing(settle_s=0.5, frame_timeout_s=2.0, ready_timeout_s=10.0)


def new():
    return sq.Sequencer(sq.Timing(TIMING.settle_s, TIMING.frame_timeout_s, TIMING.ready_timeout_s))


def feed(m, events, now=0.0):
    """Feed events; a Show is answered by the device (Shown), as the shell does. Returns (actions, now)."""
    out = []
    for ev in events:
        if isinstance(ev, tuple) and ev[0] == "wait":
            now = m.deadline() if ev[1] == "deadline" else now + ev[1]
            ev = Tick()
        acts = m.handle(ev, now)
        out += acts
        for a in acts:
            if isinstance(a, sq.Show):
                out += m.handle(sq.Shown(latched_ns=123), now)
    return out, now


READY = [sq.Ready("s1", c, True) for c in CAMS]
DELIVER0 = [sq.Delivered("s1", c, 0, True) for c in CAMS]

#: How to reach each state from a new machine (the Show of each step answered by Shown, but "showing").
PREFIXES = {
    "idle": [],
    "preparing": [sq.Start("s1", STEPS, CAMS)],
    "preparing_one_ready": [sq.Start("s1", STEPS, CAMS), READY[0]],
    "exposing": [sq.Start("s1", STEPS, CAMS), *READY],  # announced as the LEDs latch
    "exposing_one_delivered": [sq.Start("s1", STEPS, CAMS), *READY, DELIVER0[0]],
    "exposing_retry": [sq.Start("s1", STEPS, CAMS), *READY, ("wait", "deadline")],
    "exposing_last_step": [sq.Start("s1", STEPS, CAMS), *READY, *DELIVER0],
}


def reach(name):
    m = new()
    _, now = feed(m, PREFIXES[name])
    return m, now


def test_prefixes_reach_the_states_they_name():
    expect = {"idle": ("idle", None), "preparing": ("preparing", 0), "preparing_one_ready": ("preparing", 0),
              "exposing": ("exposing", 0), "exposing_one_delivered": ("exposing", 0),
              "exposing_retry": ("exposing", 0), "exposing_last_step": ("exposing", 1)}
    for name, (state, step) in expect.items():
        m, _ = reach(name)
        assert m.state == state, name
        assert (m.session.step if m.session else None) == step, name
    assert reach("exposing_retry")[0].session.attempt == 1
    assert reach("exposing_one_delivered")[0].session.delivered == {"cam0"}


# The "showing" state lasts from a Show action until the device answers; reach it without answering.
def reach_showing():
    m = new()
    m.handle(sq.Start("s1", STEPS, CAMS), 0.0)
    m.handle(READY[0], 0.0)
    acts = m.handle(READY[1], 0.0)
    assert [type(a) for a in acts] == [sq.Show] and m.state == "showing"
    return m, 0.0


EVENTS = {
    "start": sq.Start("s2", STEPS, CAMS),
    "ready_cam0": sq.Ready("s1", "cam0", True),
    "ready_cam1": sq.Ready("s1", "cam1", True),
    "ready_error": sq.Ready("s1", "cam1", False, "no Luxonis OAK device found"),
    "ready_stranger": sq.Ready("s1", "cam9", True),
    "ready_other_session": sq.Ready("s0", "cam0", False, "old"),
    "preparing_cam1": sq.Ready("s1", "cam1", False, "render 3/10", preparing=True),
    "delivered_cam0": sq.Delivered("s1", "cam0", 0, True),
    "delivered_cam1": sq.Delivered("s1", "cam1", 0, True),
    "delivered_last_cam1": sq.Delivered("s1", "cam1", 1, True),
    "delivered_error": sq.Delivered("s1", "cam0", 0, False, "sensor timeout"),
    "delivered_old_step": sq.Delivered("s1", "cam0", -5, True),
    "delivered_stranger": sq.Delivered("s1", "cam9", 0, True),
    "delivered_other_session": sq.Delivered("s0", "cam0", 0, True),
    "ready_forged": sq.Ready("s1", "cam0", False, "forged", source="cam1", pub_id=5),
    "delivered_forged": sq.Delivered("s1", "cam0", 0, True, source="evil", pub_id=5),
    "delivered_other_process": sq.Delivered("s1", "cam0", 0, True, source="cam0", pub_id=77),
    "peer_restarted": sq.PeerRestarted("separator", "signal SIGKILL"),
    "shown": sq.Shown(99),
    "show_failed": sq.ShowFailed("port vanished"),
    "device_lost": sq.DeviceLost("no PONG"),
    "abort": sq.Abort("operator"),
    "tick_early": "tick_early",
    "tick_due": "tick_due",
}
STATES = [*PREFIXES, "showing"]

ABORT = ["LightsOff", "Log", "PublishEnd"]


def base(state: str) -> str:
    """The machine's state of a table state (exposing_retry is exposing)."""
    return state.split("_")[0]


#: (state, event) -> (next state, action types, substring of the aborted reason or None)
TABLE = {
    ("idle", "start"): ("preparing", ["PublishStart", "Log"], None),
    ("idle", "abort"): ("idle", ["Refuse"], None),
    **{(s, "start"): (base(s), ["Refuse"], None) for s in STATES if s != "idle"},
    ("preparing", "ready_cam0"): ("preparing", [], None),
    ("preparing", "ready_cam1"): ("preparing", [], None),
    ("preparing_one_ready", "ready_cam0"): ("preparing", [], None),  # a repeated answer counts once
    ("preparing_one_ready", "ready_cam1"): ("showing", ["Show"], None),
    ("preparing", "ready_error"): ("idle", ABORT, "camera cam1 cannot take the session: no Luxonis OAK"),
    ("preparing_one_ready", "ready_error"): ("idle", ABORT, "camera cam1 cannot take the session"),
    ("preparing", "preparing_cam1"): ("preparing", ["Log"], None),  # still preparing: wait longer for it
    ("preparing_one_ready", "preparing_cam1"): ("preparing", ["Log"], None),
    ("preparing", "tick_due"): ("idle", ABORT, "camera cam0, cam1 not ready for the session within 10.0 s"),
    ("preparing_one_ready", "tick_due"): ("idle", ABORT, "camera cam1 not ready for the session within 10.0 s"),
    ("showing", "shown"): ("exposing", ["PublishState"], None),
    ("showing", "show_failed"): ("idle", ABORT, "light device failed at step 0 (full, cross): port vanished"),
    ("exposing", "delivered_cam0"): ("exposing", [], None),
    ("exposing", "delivered_cam1"): ("exposing", [], None),
    ("exposing_one_delivered", "delivered_cam0"): ("exposing", [], None),  # counted once
    ("exposing_one_delivered", "delivered_cam1"): ("showing", ["Show"], None),
    ("exposing", "delivered_error"): ("showing", ["Log", "Log", "Show"], None),
    ("exposing_one_delivered", "delivered_error"): ("showing", ["Log", "Log", "Show"], None),
    ("exposing_retry", "delivered_error"): ("idle", ["Log"] + ABORT, "step 0 (full, cross) failed twice: camera "
                                                                     "cam0 reported: sensor timeout"),
    ("exposing_retry", "delivered_cam0"): ("exposing", [], None),
    ("exposing_retry", "delivered_cam1"): ("exposing", [], None),
    ("exposing", "tick_due"): ("showing", ["Log", "Show"], None),
    ("exposing_one_delivered", "tick_due"): ("showing", ["Log", "Show"], None),
    ("exposing_retry", "tick_due"): ("idle", ABORT, "step 0 (full, cross) failed twice: no frame from cam0, cam1 "
                                                    "within 2.0 s of the lights settling"),
    ("exposing_last_step", "tick_due"): ("showing", ["Log", "Show"], None),
    ("exposing_last_step", "delivered_last_cam1"): ("exposing", [], None),
    **{(s, e): (base(s), ["Log"], None) for s in STATES if s != "idle"
       for e in ("ready_forged", "delivered_forged")},
    # a process other than the one that answered the SessionStart (pub_id 0 here) does not speak for cam0
    **{(s, "delivered_other_process"): (base(s), ["Log"], None)
       for s in STATES if s not in ("idle", "preparing")},
    **{(s, "device_lost"): ("idle", ABORT, "light device lost: no PONG") for s in STATES if s != "idle"},
    **{(s, "abort"): ("idle", ABORT, "operator") for s in STATES if s != "idle"},
    **{(s, "peer_restarted"): ("idle", ABORT + ["Rerun"], "node separator restarted mid-session (signal SIGKILL)")
       for s in STATES if s != "idle"},
    **{(s, e): (base(s), ["Log"], None)
       for s in STATES if s != "idle" for e in ("ready_stranger", "delivered_stranger")},
}


def apply(state, event_name):
    if state == "showing":
        m, now = reach_showing()
    else:
        m, now = reach(state)
    ev = EVENTS[event_name]
    if ev == "tick_early":
        ev, now = Tick(), now + 0.01
    elif ev == "tick_due":
        ev, now = Tick(), (m.deadline() if m.deadline() is not None else now + 1000.0)
    before = (m.state, m.deadline(), m.session and (m.session.step, m.session.attempt, frozenset(m.session.delivered),
                                                    frozenset(m.session.ready)))
    acts = m.handle(ev, now)
    return m, before, acts


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("event_name", list(EVENTS))
def test_every_event_in_every_state(state, event_name):
    m, before, acts = apply(state, event_name)
    names = [type(a).__name__ for a in acts]
    expected = TABLE.get((state, event_name))
    if expected is None:
        after = (m.state, m.deadline(), m.session and (m.session.step, m.session.attempt,
                                                       frozenset(m.session.delivered), frozenset(m.session.ready)))
        assert acts == [] and after == before, f"{event_name} in {state} must be ignored, did {names}"
        return
    next_state, action_names, reason = expected
    assert m.state == next_state and names == action_names, (m.state, names)
    ends = [a for a in acts if isinstance(a, sq.PublishEnd)]
    if reason is not None:
        (end,) = ends
        assert end.status == "aborted" and reason in end.reason, end.reason
        assert m.session is None and m.deadline() is None
        assert m.result("s1")["status"] == "aborted" and reason in m.result("s1")["reason"]
    if ends:  # the lights go dark before the end is announced
        assert names.index("LightsOff") < names.index("PublishEnd")
    if next_state in ("idle", "showing"):
        assert m.deadline() is None
    else:
        assert m.deadline() is not None


def test_a_camera_that_keeps_saying_it_prepares_is_waited_for_and_a_silent_one_is_not():
    m = new()  # ready_timeout_s 10
    feed(m, [sq.Start("s1", STEPS, CAMS), READY[0]])
    for t in (8.0, 16.0, 24.0):  # cam1 renders its session for 30 s, saying so every 8 s
        m.handle(sq.Ready("s1", "cam1", False, f"render {t:.0f}/30", preparing=True), t)
        assert m.state == "preparing" and m.deadline() == t + 10.0
    acts = m.handle(Tick(), 33.9)
    assert m.state == "preparing" and acts == []
    acts = m.handle(sq.Ready("s1", "cam1", True), 33.9)
    assert m.state == "showing" and [type(a) for a in acts] == [sq.Show]

    m = new()  # cam0 says nothing while cam1 keeps preparing: cam0 aborts the session at 10 s
    feed(m, [sq.Start("s1", STEPS, CAMS)])
    m.handle(sq.Ready("s1", "cam1", False, "", preparing=True), 8.0)
    assert m.deadline() == 10.0
    (end,) = [a for a in m.handle(Tick(), 10.0) if isinstance(a, sq.PublishEnd)]
    assert "camera cam0 not ready for the session within 10.0 s" in end.reason

    m = new()  # cam1 prepared for a while, then fell silent
    feed(m, [sq.Start("s1", STEPS, CAMS), READY[0]])
    m.handle(sq.Ready("s1", "cam1", False, "", preparing=True), 5.0)
    (end,) = [a for a in m.handle(Tick(), 15.0) if isinstance(a, sq.PublishEnd)]
    assert "camera cam1 not ready for the session: silent for 10.0 s while preparing" in end.reason


def test_a_complete_session_end_to_end():
    m = new()
    acts, now = feed(m, [sq.Start("s1", STEPS, CAMS), *READY, *DELIVER0,
                         sq.Delivered("s1", "cam0", 1, True), sq.Delivered("s1", "cam1", 1, True)])
    states = [a for a in acts if isinstance(a, sq.PublishState)]
    assert [(s.step, s.pattern, s.polarization, s.latched_ns) for s in states] == [(0, "full", "cross", 123),
                                                                                 (1, "full", "parallel", 123)]
    (end,) = [a for a in acts if isinstance(a, sq.PublishEnd)]
    assert (end.status, end.steps_done, end.frames_expected, end.frames_received, end.retries) == \
        ("complete", 2, 4, 4, 0)
    assert m.state == "idle" and m.result("s1")["status"] == "complete"
    assert [type(a).__name__ for a in acts[-3:]] == ["LightsOff", "Log", "PublishEnd"]


def test_the_state_is_announced_at_the_latch_and_the_frames_awaited_past_the_settle_time():
    """The cameras expose from settle_s after the latch (they know it from the SessionStart): the state goes out
    at once, so its way to them overlaps the settle time; the frame timeout counts from the settled lights."""
    m = new()  # settle 0.5 s, frame timeout 2 s
    feed(m, [sq.Start("s1", STEPS, CAMS), *READY[:1]], now=0.0)
    (show,) = m.handle(READY[1], 3.0)
    (state,) = m.handle(sq.Shown(latched_ns=7_000), 3.0)
    assert isinstance(show, sq.Show) and isinstance(state, sq.PublishState) and state.latched_ns == 7_000
    assert m.state == "exposing" and m.deadline() == 3.0 + 0.5 + 2.0
    assert m.handle(Tick(), 5.49) == [] and m.state == "exposing"
    assert [type(a).__name__ for a in m.handle(Tick(), 5.5)] == ["Log", "Show"]


def test_a_rerun_is_linked_to_the_session_it_repeats_and_happens_once():
    m = new()
    acts = m.handle(sq.Start("s1", STEPS, CAMS), 0.0) + m.handle(sq.PeerRestarted("roughness", "exit code 1"), 1.0)
    (rerun,) = [a for a in acts if isinstance(a, sq.Rerun)]
    assert (rerun.of, rerun.session, rerun.steps) == ("s1", "s1.r1", STEPS)
    assert m.result("s1")["rerun"] == "s1.r1"  # at once: a waiting capture follows it
    m.handle(sq.Start("s1.r1", rerun.steps, rerun.cameras, rerun_of="s1"), 1.0)
    acts = m.handle(sq.PeerRestarted("roughness", "exit code 1"), 2.0)
    assert not [a for a in acts if isinstance(a, sq.Rerun)], "reruns: 1 means one rerun, not a loop"
    assert m.result("s1.r1")["status"] == "aborted"


def test_ready_timeout_zero_shows_at_once_and_late_answers_are_ignored():
    m = sq.Sequencer(sq.Timing(0.0, 1.0, 0.0))
    acts = m.handle(sq.Start("s1", STEPS, CAMS), 0.0)
    assert [type(a).__name__ for a in acts] == ["PublishStart", "Log", "Show"]
    m.handle(sq.Shown(1), 0.0)
    assert m.handle(sq.Ready("s1", "cam0", False, "late"), 0.0) == [] and m.state == "exposing"


def test_results_are_bounded_and_the_running_session_reports_itself():
    m = sq.Sequencer(sq.Timing(0.0, 1.0, 0.0))
    for i in range(sq.MAX_RESULTS + 5):
        m.handle(sq.Start(f"s{i}", STEPS, ()), 0.0)
        if i < sq.MAX_RESULTS + 4:
            m.handle(sq.Abort("x"), 0.0)
    assert m.result(f"s{sq.MAX_RESULTS + 4}") == {"status": "running", "step": 0}
    assert len(m.results) == sq.MAX_RESULTS and m.result("s0") is None
    assert m.handle(sq.Start("again", (), ()), 0.0) == [sq.Refuse("session s36 is still running")]


# ---------------------------------------------------------------- random walks

EVENT_POOL = st.sampled_from(list(EVENTS.values()) + [sq.Start("s1", STEPS, CAMS), sq.Start("s1", STEPS, ())])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(EVENT_POOL, st.floats(0.0, 12.0)), max_size=40))
def test_random_event_sequences_keep_the_invariants(seq):
    m = new()
    now = 0.0
    started = ended = 0
    lit = False
    for ev, dt in seq:
        now += dt
        if isinstance(ev, str):
            ev = Tick()
        acts = m.handle(ev, now)
        for a in acts:
            if isinstance(a, sq.Show):
                acts += m.handle(sq.Shown(int(now * 1e9)), now)
        for a in acts:
            assert not isinstance(a, (Log,)) or a.level in LEVELS
            if isinstance(a, sq.PublishStart):
                started += 1
                assert ended == started - 1, "a session starts only after the previous one ended"
            elif isinstance(a, sq.Show):
                lit = True
            elif isinstance(a, sq.LightsOff):
                lit = False
            elif isinstance(a, sq.PublishEnd):
                ended += 1
                assert not lit, "every end turns the lights off first"
                assert a.frames_received <= a.frames_expected and 0 <= a.steps_done <= a.steps_total
            elif isinstance(a, sq.PublishState):
                assert m.state == "exposing" and a.step == m.session.step
        assert (m.session is None) == (m.state == "idle")
        assert started - ended == (0 if m.session is None else 1)
        d = m.deadline()
        assert (d is None) == (m.state in ("idle", "showing"))
