"""The separator's pairing and the roughness node's collection as pure machines: every event in every state.

As for the sequencer, each table lists what a (state, event) pair must do and
every pair not listed must change nothing and do nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.types import Frame, SeparatedFrame, SessionEnd, SessionStart
from lightstage.nodes.roughness import collect as co
from lightstage.nodes.runtime.machine import Log, Tick
from lightstage.nodes.separator import pairing as pa

LAYOUT = even_layout(16)
IMG = np.full((4, 4), 500, np.uint16)


def start(session="s1", patterns=("full", "x"), cameras=("cam0",), layout=None):
    return SessionStart(pattern_set="custom", patterns=list(patterns), polarizations=["cross", "parallel"],
                        cameras=list(cameras), layout=layout or LAYOUT.to_dict(), layout_hash=LAYOUT.hash,
                        bit_depth=16, settle_s=0.0, session=session)


def end(session="s1", status="aborted"):
    return SessionEnd(status=status, reason="", steps_total=4, steps_done=1, frames_expected=4, frames_received=1,
                      retries=0, session=session)


def frame(pattern="full", pol="cross", session="s1", img=IMG, step=0):
    return Frame(camera="cam0", pattern=pattern, polarization=pol, step=step, exposure_s=0.01, gain=1.0,
                 black_level=0.0, white_level=65535.0, bit_depth=16, intrinsics=[1.0] * 9, pose=[0.0] * 16,
                 noise={}, radiance_scale=0.0, backend="test", image=img, session=session)


def signature(actions) -> list:
    return [a.event if isinstance(a, Log) else type(a).__name__ for a in actions]


def run(machine, events, now=0.0):
    out = []
    for ev in events:
        if isinstance(ev, float):
            now += ev
            ev = Tick()
        out += machine.handle(ev, now)
    return out, now


# ---------------------------------------------------------------- pairing

CFG = pa.PairingConfig(exposure_rtol=1e-6, max_pending=4, end_grace_s=1.0, start_wait_s=5.0)
P_STATES = {
    "empty": [],
    "held": [pa.FrameArrived(frame())],
    "started": [pa.SessionStarted(start())],
    "pending_cross": [pa.SessionStarted(start()), pa.FrameArrived(frame())],
    "closing": [pa.SessionStarted(start()), pa.FrameArrived(frame()), pa.SessionEnded(end())],
    "closing_empty": [pa.SessionStarted(start()), pa.SessionEnded(end())],
    "closed": [pa.SessionStarted(start()), pa.FrameArrived(frame()), pa.FrameArrived(frame(pol="parallel")),
               pa.SessionEnded(end()), 2.0],
    "end_before_start": [pa.FrameArrived(frame()), pa.SessionEnded(end())],
}
P_EVENTS = {
    "start_s1": pa.SessionStarted(start()),
    "start_s2": pa.SessionStarted(start("s2")),
    "cross": pa.FrameArrived(frame()),
    "parallel": pa.FrameArrived(frame(pol="parallel", img=IMG + 10)),
    "parallel_wrong_shape": pa.FrameArrived(frame(pol="parallel", img=np.zeros((4, 5), np.uint16))),
    "bad_polarization": pa.FrameArrived(frame(pol="circular")),
    "other_session": pa.FrameArrived(frame(session="s9")),
    "end_s1": pa.SessionEnded(end()),
    "tick_early": 0.5,
    "tick_late": 6.0,
}
P_TABLE = {
    ("empty", "cross"): [],  # held for its session
    ("empty", "parallel"): [], ("empty", "parallel_wrong_shape"): [], ("empty", "bad_polarization"): [],
    ("empty", "other_session"): [],
    **{(s, "other_session"): [] for s in P_STATES},
    ("held", "cross"): [], ("held", "parallel"): [], ("held", "parallel_wrong_shape"): [],
    ("held", "bad_polarization"): [],
    ("held", "start_s1"): [],  # the held frame is now pending
    ("held", "tick_late"): ["separator.unknown_session"],
    ("started", "cross"): [], ("started", "parallel"): [], ("started", "parallel_wrong_shape"): [],
    ("started", "bad_polarization"): ["separator.bad_frame"],
    ("pending_cross", "parallel"): ["PublishSeparated"],
    ("pending_cross", "parallel_wrong_shape"): ["separator.mismatch"],
    ("pending_cross", "cross"): ["separator.duplicate"],
    ("pending_cross", "bad_polarization"): ["separator.bad_frame"],
    ("closing", "parallel"): ["PublishSeparated"],  # within the grace
    ("closing", "parallel_wrong_shape"): ["separator.mismatch"],
    ("closing", "cross"): ["separator.duplicate"],
    ("closing", "bad_polarization"): ["separator.bad_frame"],
    ("closing", "tick_late"): ["separator.unpaired"],
    ("closing_empty", "cross"): [], ("closing_empty", "parallel"): [], ("closing_empty", "parallel_wrong_shape"): [],
    ("closing_empty", "bad_polarization"): ["separator.bad_frame"],
    ("closing_empty", "tick_late"): ["separator.never_arrived"],  # the end says full/cross was delivered
    ("closing_empty", "tick_early"): [],  # waits for it: end_grace_s after the end
    **{("closed", e): ["separator.late_frame"] for e in ("cross", "parallel", "parallel_wrong_shape",
                                                         "bad_polarization")},
    **{("end_before_start", e): [] for e in ("cross", "parallel", "parallel_wrong_shape", "bad_polarization")},
    ("end_before_start", "start_s1"): [],  # the held frame and end are taken: the session closes on them
    ("end_before_start", "tick_late"): ["separator.unknown_session", "separator.unknown_end"],
    **{(s, "end_s1"): [] for s in P_STATES},  # the end is noted: the grace starts
    **{(s, e): [] for s in P_STATES for e in ("start_s1", "start_s2") if (s, e) != ("held", "start_s1")},
}


def p_snapshot(m: pa.Pairing):
    return (dict(m.counts), sorted(m.pending), dict(m.closing), sorted(m.sessions), len(m.early), m.deadline())


@pytest.mark.parametrize("state", list(P_STATES))
@pytest.mark.parametrize("event_name", list(P_EVENTS))
def test_pairing_every_event_in_every_state(state, event_name):
    m = pa.Pairing(pa.PairingConfig(**vars(CFG)))
    _, now = run(m, P_STATES[state])
    before = p_snapshot(m)
    acts, _ = run(m, [P_EVENTS[event_name]], now)
    got = signature(acts)
    if (state, event_name) not in P_TABLE:
        assert got == [] and p_snapshot(m) == before, f"{event_name} in {state} must be ignored, did {got}"
        return
    assert got == P_TABLE[(state, event_name)]
    for a in acts:
        if isinstance(a, pa.PublishSeparated):
            sep = a.message
            assert sep.session == "s1" and sep.pattern == "full" and np.allclose(sep.specular, 10 / 0.01)


def test_pairing_accounts_for_every_frame():
    m = pa.Pairing(pa.PairingConfig(**vars(CFG)))
    events = [pa.FrameArrived(frame(pattern=p, pol=pol, step=i)) for i, (p, pol) in
              enumerate([("full", "cross"), ("x", "cross"), ("full", "parallel")])]
    acts, now = run(m, [*events, pa.SessionStarted(start()), pa.SessionEnded(end()), 2.0])
    assert signature(acts) == ["PublishSeparated", "separator.unpaired"]
    assert m.counts["pairs"] == 1 and m.counts["unpaired"] == 1 and not m.pending and m.deadline() is None


def test_pairing_bounds_what_it_keeps_and_reports_the_rest():
    m = pa.Pairing(pa.PairingConfig(**vars(CFG)))
    run(m, [pa.SessionStarted(start(patterns=[f"p{i}" for i in range(8)]))])
    acts, _ = run(m, [pa.FrameArrived(frame(pattern=f"p{i}")) for i in range(6)])
    assert signature(acts) == ["separator.unpaired"] * 2 and len(m.pending) == 4
    acts, _ = run(m, [pa.FrameArrived(frame(session=f"never{i}")) for i in range(6)])
    assert signature(acts) == ["separator.unknown_session"] * 2 and len(m.early) == 4


# ---------------------------------------------------------------- collection

C_CFG = dict(start_wait_s=5.0, end_grace_s=1.0, exit_when_idle_s=0.0)  # idle exit: its own tests below


def sep(pattern, session="s1"):
    return SeparatedFrame(camera="cam0", pattern=pattern, exposure_s=0.01, units="radiance", intrinsics=[1.0] * 9,
                          pose=[0.0] * 16, noise={}, specular=np.zeros((4, 4), np.float32),
                          diffuse=np.zeros((4, 4), np.float32), saturated=np.zeros((4, 4), np.uint8), session=session)


C_STATES = {
    "empty": [],
    "held": [co.PatternArrived(sep("full"))],
    "started": [co.SessionStarted(start())],
    "collecting": [co.SessionStarted(start()), co.PatternArrived(sep("full"))],
    "computed": [co.SessionStarted(start()), co.PatternArrived(sep("full")), co.PatternArrived(sep("x"))],
    "closing": [co.SessionStarted(start()), co.PatternArrived(sep("full")), co.SessionEnded(end())],
    "closing_without_full": [co.SessionStarted(start()), co.PatternArrived(sep("x")), co.SessionEnded(end())],
    "closed": [co.SessionStarted(start()), co.SessionEnded(end()), 1.5],
}
C_EVENTS = {
    "start_s1": co.SessionStarted(start()),
    "start_bad_layout": co.SessionStarted(start("s3", layout={"directions": [1, 2]})),
    "full": co.PatternArrived(sep("full")),
    "x": co.PatternArrived(sep("x")),
    "other_session": co.PatternArrived(sep("full", session="s9")),
    "end_s1": co.SessionEnded(end()),
    "computed_s1": co.Computed("s1", "cam0", {"folder": "f", "complete": True, "missing": []}),
    "tick_early": 0.5,
    "tick_grace": 1.5,
    "tick_late": 6.0,
}
C_TABLE = {
    **{(s, "start_bad_layout"): ["roughness.bad_session"] for s in C_STATES},
    **{(s, "start_s1"): ["PrepareTable"] for s in C_STATES},
    ("held", "start_s1"): ["PrepareTable"],  # and the held frame is collected
    **{(s, "other_session"): [] for s in C_STATES},
    ("empty", "full"): [], ("empty", "x"): [], ("held", "full"): [], ("held", "x"): [],
    ("held", "tick_late"): ["roughness.unknown_session"],
    ("started", "full"): [], ("started", "x"): [],
    ("collecting", "full"): [], ("collecting", "x"): ["Compute"],
    ("computed", "full"): ["roughness.late_frame"], ("computed", "x"): ["roughness.late_frame"],
    ("closing", "x"): ["Compute"], ("closing", "full"): [],
    ("closing", "tick_grace"): ["roughness.missing_patterns", "Compute"],
    ("closing", "tick_late"): ["roughness.missing_patterns", "Compute"],
    ("closing_without_full", "full"): ["Compute"], ("closing_without_full", "x"): [],
    ("closing_without_full", "tick_grace"): ["roughness.missing_patterns", "roughness.no_maps"],
    ("closing_without_full", "tick_late"): ["roughness.missing_patterns", "roughness.no_maps"],
    ("closed", "full"): ["roughness.late_frame"], ("closed", "x"): ["roughness.late_frame"],

    **{(s, "computed_s1"): [] for s in C_STATES},
    **{(s, "end_s1"): [] for s in ("empty", "held", "started", "collecting", "computed", "closed")},
}
#: pairs whose state changes although they act not (an end recorded, a result kept, a frame collected)
C_QUIET_CHANGES = {(s, "end_s1") for s in ("empty", "held", "started", "collecting", "computed", "closed")} | \
    {(s, "computed_s1") for s in C_STATES} | {(s, e) for s in ("empty", "held") for e in ("full", "x", "other_session")}
C_QUIET_CHANGES |= {(s, "other_session") for s in C_STATES} | \
    {("started", "full"), ("started", "x"), ("collecting", "full"), ("closing", "full"),
     ("closing_without_full", "x")}


def c_snapshot(m: co.Collector):
    return (sorted(m.frames), sorted(m.done), sorted(m.open_sessions), sorted(m.closing), len(m.early),
            m.computed, m.unknown, repr(m.results), m.deadline())


@pytest.mark.parametrize("state", list(C_STATES))
@pytest.mark.parametrize("event_name", list(C_EVENTS))
def test_collector_every_event_in_every_state(state, event_name):
    m = co.Collector(co.CollectConfig(**C_CFG))
    _, now = run(m, C_STATES[state])
    before = c_snapshot(m)
    acts, _ = run(m, [C_EVENTS[event_name]], now)
    got = signature(acts)
    if (state, event_name) not in C_TABLE:
        assert got == [] and c_snapshot(m) == before, f"{event_name} in {state} must be ignored, did {got}"
        return
    assert got == C_TABLE[(state, event_name)]
    if got == [] and (state, event_name) not in C_QUIET_CHANGES:
        assert c_snapshot(m) == before
    for a in acts:
        if isinstance(a, co.Compute):
            assert (a.session, a.camera) == ("s1", "cam0") and "full" in a.frames
            assert ("s1", "cam0") in m.done
        if isinstance(a, co.Stop):
            assert not m.open_sessions and m.deadline() is None


def test_collector_results_and_idle_exit():
    m = co.Collector(co.CollectConfig(**{**C_CFG, "exit_when_idle_s": 2.0}))
    acts, now = run(m, [co.SessionStarted(start()), co.PatternArrived(sep("x")), co.SessionEnded(end()), 1.5])
    assert m.results["s1"]["cam0"] == {"error": "no 'full' pattern: no map can be computed"}
    acts, now = run(m, [co.SessionStarted(start("s2"))], now)  # a new session keeps the node up
    acts, now = run(m, [3.0], now)
    assert "Stop" not in signature(acts)
    acts, now = run(m, [co.SessionEnded(end("s2")), 1.5, 2.5], now)
    assert signature(acts)[-2:] == ["roughness.idle", "Stop"]


def test_a_slow_separator_does_not_turn_a_complete_session_partial():
    # The end comes straight from the lights; the separated patterns 7 s later (a stalled separator):
    # the end says both were delivered, so the collector waits for them and makes complete maps.
    m = co.Collector(co.CollectConfig(start_wait_s=5.0, end_grace_s=30.0))
    complete = SessionEnd(status="complete", reason="", steps_total=4, steps_done=4, frames_expected=4,
                          frames_received=4, retries=0, session="s1")
    acts, now = run(m, [co.SessionStarted(start()), co.SessionEnded(complete), 5.0, 2.0])
    assert signature(acts) == ["PrepareTable"]
    acts, now = run(m, [co.PatternArrived(sep("full")), co.PatternArrived(sep("x"))], now)
    assert signature(acts) == ["Compute"] and set(acts[0].frames) == {"full", "x"}
    acts, now = run(m, [1.5], now)
    assert signature(acts) == [] and not m.closing  # closed, nothing missing


def test_the_separator_waits_for_delivered_frames_and_names_those_that_never_came():
    m = pa.Pairing(pa.PairingConfig(end_grace_s=30.0))
    complete = SessionEnd(status="complete", reason="", steps_total=4, steps_done=4, frames_expected=4,
                          frames_received=4, retries=0, session="s1")
    acts, now = run(m, [pa.SessionStarted(start()), pa.SessionEnded(complete), pa.FrameArrived(frame()), 7.0,
                        pa.FrameArrived(frame(pol="parallel"))])
    assert signature(acts) == ["PublishSeparated"]
    acts, now = run(m, [29.0], now)
    assert signature(acts) == []
    acts, now = run(m, [1.5], now)
    assert signature(acts) == ["separator.never_arrived"]
    assert "cam0/x/cross" in acts[0].text and "cam0/x/parallel" in acts[0].text


def test_collector_idle_exit_without_any_session_and_not_while_frames_wait():
    m = co.Collector(co.CollectConfig(start_wait_s=5.0, end_grace_s=1.0, exit_when_idle_s=2.0))
    acts, now = run(m, [co.PatternArrived(sep("full", session="ghost")), 3.0])
    assert "Stop" not in signature(acts), "a frame still waits for its session's start"
    acts, now = run(m, [3.0], now)  # the wait is over: reported; nothing else came for 6 s: idle
    assert signature(acts) == ["roughness.unknown_session", "roughness.idle", "Stop"]
    m = co.Collector(co.CollectConfig(exit_when_idle_s=2.0))
    acts, now = run(m, [0.0, 1.0, 1.5])  # nothing ever came: a replay of a recording without a session
    assert signature(acts) == ["roughness.idle", "Stop"]
