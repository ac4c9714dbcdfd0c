"""Pairing cross and parallel frames per (session, camera, pattern): a pure state machine.

Events: :class:`SessionStarted` (a SessionStart: the session's calibration),
:class:`FrameArrived` (a Frame), :class:`SessionEnded` (a SessionEnd) and
:class:`~nodes.runtime.machine.Tick`. Actions: :class:`PublishSeparated`
(the separated pattern, computed here by the pure
:func:`~nodes.separator.separate.separate`) and
:class:`~nodes.runtime.machine.Log`.

* A frame whose session has not started here is held (``start_wait_s``)
  and paired once the start arrives; if it never does, it is reported.
* A pair is separated as soon as both polarizations are in; a second frame
  of the same (camera, pattern, polarization) replaces the first (a retried
  step) and is counted as a duplicate.
* A SessionEnd says which frames the session delivered
  (:func:`messages.types.delivered_frames`). Once all of them are in, the
  session closes :data:`SETTLE_S` after the last one; while some are still
  on their way (a busy or restarted node upstream), it waits up to
  ``end_grace_s`` after the last frame or end it received. Closing reports
  every frame left without its partner and every delivered frame that never
  arrived; a frame of a closed session is reported as late.
* At most ``max_pending`` unpaired frames per session are kept (the oldest
  go first, reported).
* A session photographed in one polarization state only, or of patterns
  without moments (a calibration sequence: one LED at a time) has nothing to
  separate: it is announced once and its frames are counted as
  ``not_separated`` (the recorder keeps them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lightstage.messages.types import Frame, SeparatedFrame, SessionEnd, SessionStart, camera_calibration, delivered_frames
from lightstage.nodes.runtime.machine import Log, Tick
from lightstage.nodes.runtime.sessions import EarlyMessages
from .hdr import MergeError
from .separate import PairError, separate_sets

MAX_SESSIONS = 8  # sessions whose calibration is kept
SETTLE_S = 1.0  # after the last expected frame: room for frames of a step some cameras delivered


@dataclass(frozen=True)
class SessionStarted:
    start: SessionStart


@dataclass(frozen=True)
class FrameArrived:
    frame: Frame


@dataclass(frozen=True)
class SessionEnded:
    end: SessionEnd


@dataclass(frozen=True)
class PublishSeparated:
    message: SeparatedFrame


@dataclass
class PairingConfig:
    exposure_rtol: float = 1e-6
    max_pending: int = 64
    end_grace_s: float = 30.0
    start_wait_s: float = 10.0
    hold_max_bytes: int = 2 << 30


@dataclass
class _Closing:
    end: SessionEnd
    expected: set  # (camera, pattern, polarization) the end says were delivered
    last: float  # when the end or the session's last frame arrived


@dataclass
class Pairing:
    config: PairingConfig
    sessions: dict[str, SessionStart] = field(default_factory=dict)
    #: (session, camera, pattern, polarization) -> {bracket: frame}: one frame, or the exposures of an HDR set
    pending: dict[tuple, dict[int, Frame]] = field(default_factory=dict)
    arrived: dict[str, set] = field(default_factory=dict)  # session -> (camera, pattern, polarization) taken
    closing: dict[str, _Closing] = field(default_factory=dict)  # sessions whose end arrived
    closed: dict[str, None] = field(default_factory=dict)  # the latest closed sessions, oldest first
    counts: dict[str, int] = field(default_factory=lambda: {"pairs": 0, "errors": 0, "duplicates": 0, "unpaired": 0,
                                                              "unknown_session": 0, "late": 0, "never_arrived": 0,
                                                              "not_separated": 0})

    def __post_init__(self):
        self.early = EarlyMessages(self.config.start_wait_s, max_messages=self.config.max_pending,
                                   max_bytes=self.config.hold_max_bytes)

    def _close_at(self, session: str) -> float:
        c = self.closing[session]
        waiting = c.expected - self.arrived.get(session, set())
        return c.last + (self.config.end_grace_s if waiting else min(SETTLE_S, self.config.end_grace_s))

    def deadline(self) -> float | None:
        times = [self._close_at(s) for s in self.closing]
        if (d := self.early.deadline()) is not None:
            times.append(d)
        return min(times, default=None)

    def handle(self, event, now: float) -> list:
        if isinstance(event, SessionStarted):
            return self._start(event.start, now)
        if isinstance(event, FrameArrived):
            return self._frame(event.frame, now)
        if isinstance(event, SessionEnded):
            end = event.end
            start = self.sessions.get(end.session)
            if start is None:  # it overtook its SessionStart too: it waits with the frames
                return [self._unknown(m, why) for m, why in self.early.hold(end.session, end, now)]
            if not separable(start):
                return []
            if end.session in self.closing:  # a second end (a replay's correction): a smaller claim wins
                c = self.closing[end.session]
                c.expected &= delivered_frames(start, end)
            elif end.session not in self.closed:
                # the last frames may still be on their way from the cameras
                self.closing[end.session] = _Closing(end, delivered_frames(start, end), now)
            return []
        if isinstance(event, Tick):
            return self._tick(now)
        raise TypeError(f"pairing takes no {type(event).__name__} event")

    # ------------------------------------------------------------ transitions

    def _start(self, start: SessionStart, now: float) -> list:
        self.sessions[start.session] = start
        self.arrived.setdefault(start.session, set())
        while len(self.sessions) > MAX_SESSIONS:  # keep the latest few sessions' calibration
            old = next(iter(self.sessions))
            self.sessions.pop(old)
            self.arrived.pop(old, None)
        out = []
        if not separable(start):
            out.append(Log("info", "separator.not_separated", f"session {start.session} ({start.pattern_set}, "
                           f"{'/'.join(start.polarizations)}) has nothing to separate (a calibration sequence)",
                           {"session": start.session}))
        for m in self.early.release(start.session):
            out += self.handle(SessionEnded(m), now) if isinstance(m, SessionEnd) else self._frame(m, now)
        return out

    def _tick(self, now: float) -> list:
        out = [self._unknown(f, why) for f, why in self.early.expire(now)]
        for session in [s for s in self.closing if self._close_at(s) <= now]:
            out += self._close(session)
        return out

    def _unknown(self, f, why: str) -> Log:
        if isinstance(f, SessionEnd):
            return Log("debug", "separator.unknown_end", f"SessionEnd of session {f.session!r}, which never started "
                       f"here ({why})", {"session": f.session})
        self.counts["unknown_session"] += 1
        return Log("error", "separator.unknown_session", f"frame {f.camera}/{f.pattern}/{f.polarization} step "
                   f"{f.step} belongs to session {f.session!r}, which never started here ({why})",
                   {"camera": f.camera, "session": f.session, "step": f.step})

    def _frame(self, f: Frame, now: float) -> list:
        start = self.sessions.get(f.session)
        if start is None:
            return [self._unknown(m, why) for m, why in self.early.hold(f.session, f, now)]
        if f.session in self.closed:
            self.counts["late"] += 1
            return [Log("warning", "separator.late_frame", f"frame {f.camera}/{f.pattern}/{f.polarization} of session "
                        f"{f.session} arrived after the session closed; ignored", {"camera": f.camera,
                                                                                   "session": f.session})]
        if not separable(start):
            self.counts["not_separated"] += 1
            return []
        if f.polarization not in ("cross", "parallel"):
            self.counts["errors"] += 1
            return [Log("error", "separator.bad_frame", f"frame {f.camera}/{f.pattern} step {f.step} has polarization "
                        f"{f.polarization!r}", {"camera": f.camera, "session": f.session})]
        out = []
        if f.session in self.closing:
            self.closing[f.session].last = now
        key = (f.session, f.camera, f.pattern, f.polarization)
        held = self.pending.get(key)
        if held is not None and (f.bracket in held or f.bracket == 0 or _brackets(held) != f.brackets
                                 or len(held) == _brackets(held)):
            # a retried step photographs its set again: the newer one wins
            self.counts["duplicates"] += 1
            out.append(Log("warning", "separator.duplicate", f"second {f.polarization} frame for {f.camera}/"
                           f"{f.pattern} (step {f.step}); keeping the newer", {"camera": f.camera, "session": f.session}))
            held = None
        held = self.pending[key] = {**(held or {}), f.bracket: f}
        if len(held) == f.brackets:
            self.arrived.setdefault(f.session, set()).add((f.camera, f.pattern, f.polarization))
        other = (f.session, f.camera, f.pattern, "parallel" if f.polarization == "cross" else "cross")
        if not (_complete(held) and _complete(self.pending.get(other))):
            return out + self._limit(f.session)
        cross = _ordered(self.pending.pop(key if f.polarization == "cross" else other))
        parallel = _ordered(self.pending.pop(other if f.polarization == "cross" else key))
        leaks = camera_calibration(start.calibration, f.camera)
        try:
            sep = separate_sets(cross, parallel, **leaks, exposure_rtol=self.config.exposure_rtol)
        except (PairError, MergeError) as exc:
            self.counts["errors"] += 1
            return out + [Log("error", "separator.mismatch", str(exc), {"camera": f.camera, "session": f.session,
                                                                       "pattern": f.pattern,
                                                                       "steps": [cross[0].step, parallel[0].step]})]
        self.counts["pairs"] += 1
        return out + [PublishSeparated(SeparatedFrame(
            camera=f.camera, pattern=f.pattern, exposure_s=cross[-1].exposure_s, units=sep.units,
            intrinsics=list(cross[0].intrinsics), pose=list(cross[0].pose), noise=sep.noise, specular=sep.specular,
            diffuse=sep.diffuse, saturated=sep.saturated, exposure_scale=sep.exposure_scale,
            linearity=sep.linearity, distortion=list(cross[0].distortion), session=f.session,
            capture_ns=min(cross[0].capture_ns, parallel[0].capture_ns)))]

    def _limit(self, session: str) -> list:
        keys = [k for k in self.pending if k[0] == session]
        out = []
        while len(keys) > self.config.max_pending:
            f = _ordered(self.pending.pop(keys.pop(0)))[0]
            self.counts["unpaired"] += 1
            out.append(Log("error", "separator.unpaired", f"dropping unpaired {f.polarization} frame {f.camera}/"
                           f"{f.pattern} (step {f.step}): too many pending", {"camera": f.camera, "session": session}))
        return out

    def _close(self, session: str) -> list:
        c = self.closing.pop(session)
        self.closed[session] = None
        while len(self.closed) > 4 * MAX_SESSIONS:
            self.closed.pop(next(iter(self.closed)))
        why = f"session {session} ended ({c.end.status})"
        out = []
        never = sorted(c.expected - self.arrived.get(session, set()))
        if never:
            self.counts["never_arrived"] += len(never)
            out.append(Log("error", "separator.never_arrived", f"{why}: {len(never)} frame(s) the cameras delivered "
                           f"never reached the separator within {self.config.end_grace_s:g} s: "
                           f"{', '.join('/'.join(k) for k in never[:8])}{' ...' if len(never) > 8 else ''}",
                           {"session": session, "frames": ["/".join(k) for k in never]}))
        for k in [k for k in self.pending if k[0] == session]:
            f = _ordered(self.pending.pop(k))[0]
            self.counts["unpaired"] += 1
            out.append(Log("error", "separator.unpaired", f"{why}: {f.polarization} frame {f.camera}/{f.pattern} "
                           f"(step {f.step}) has no partner", {"camera": f.camera, "session": session,
                                                              "pattern": f.pattern}))
        return out


def separable(start: SessionStart) -> bool:
    """Both polarization states, and gradient patterns the roughness node decodes (a calibration sequence of
    one light at a time is solved from the raw photographs by ``lightstage calibrate``)."""
    from lightstage.messages.patterns import moments_of
    if set(start.polarizations) != {"cross", "parallel"}:
        return False
    try:
        return bool(moments_of(start.patterns))
    except (KeyError, ValueError):
        return True  # an unknown set: let the pairing and the roughness node judge it


def _brackets(held: dict) -> int:
    return next(iter(held.values())).brackets


def _complete(held: dict | None) -> bool:
    return bool(held) and len(held) == _brackets(held)


def _ordered(held: dict) -> list:
    return [held[b] for b in sorted(held)]
