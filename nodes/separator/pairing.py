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
* After a SessionEnd, frames still on their way get ``end_grace_s``; then
  every frame left without its partner is reported as unpaired.
* At most ``max_pending`` unpaired frames per session are kept (the oldest
  go first, reported).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from messages.types import Frame, SeparatedFrame, SessionEnd, SessionStart
from nodes.runtime.machine import Log, Tick
from nodes.runtime.sessions import EarlyMessages
from .separate import PairError, separate

MAX_SESSIONS = 8  # sessions whose calibration is kept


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
    end_grace_s: float = 5.0
    start_wait_s: float = 10.0


@dataclass
class Pairing:
    config: PairingConfig
    sessions: dict[str, SessionStart] = field(default_factory=dict)
    pending: dict[tuple, Frame] = field(default_factory=dict)  # (session, camera, pattern, polarization) -> frame
    closing: dict[str, tuple[float, str]] = field(default_factory=dict)  # session -> (when, why) after its end
    counts: dict[str, int] = field(default_factory=lambda: {"pairs": 0, "errors": 0, "duplicates": 0, "unpaired": 0,
                                                              "unknown_session": 0})

    def __post_init__(self):
        self.early = EarlyMessages(self.config.start_wait_s, max_messages=self.config.max_pending)

    def deadline(self) -> float | None:
        return min([t for t, _ in self.closing.values()] + [d for d in [self.early.deadline()] if d is not None],
                   default=None)

    def handle(self, event, now: float) -> list:
        if isinstance(event, SessionStarted):
            return self._start(event.start, now)
        if isinstance(event, FrameArrived):
            return self._frame(event.frame, now)
        if isinstance(event, SessionEnded):
            end = event.end
            # the last frames may still be on their way from the cameras
            self.closing.setdefault(end.session, (now + self.config.end_grace_s,
                                                  f"session {end.session} ended ({end.status})"))
            return []
        if isinstance(event, Tick):
            return self._tick(now)
        raise TypeError(f"pairing takes no {type(event).__name__} event")

    # ------------------------------------------------------------ transitions

    def _start(self, start: SessionStart, now: float) -> list:
        self.sessions[start.session] = start
        while len(self.sessions) > MAX_SESSIONS:  # keep the latest few sessions' calibration
            self.sessions.pop(next(iter(self.sessions)))
        out = []
        for f in self.early.release(start.session):
            out += self._frame(f, now)
        return out

    def _tick(self, now: float) -> list:
        out = [self._unknown(f, why) for f, why in self.early.expire(now)]
        for session, (when, why) in list(self.closing.items()):
            if when <= now:
                del self.closing[session]
                out += self._expire(session, why)
        return out

    def _unknown(self, f: Frame, why: str) -> Log:
        self.counts["unknown_session"] += 1
        return Log("error", "separator.unknown_session", f"frame {f.camera}/{f.pattern}/{f.polarization} step "
                   f"{f.step} belongs to session {f.session!r}, which never started here ({why})",
                   {"camera": f.camera, "session": f.session, "step": f.step})

    def _frame(self, f: Frame, now: float) -> list:
        start = self.sessions.get(f.session)
        if start is None:
            return [self._unknown(m, why) for m, why in self.early.hold(f.session, f, now)]
        if f.polarization not in ("cross", "parallel"):
            self.counts["errors"] += 1
            return [Log("error", "separator.bad_frame", f"frame {f.camera}/{f.pattern} step {f.step} has polarization "
                        f"{f.polarization!r}", {"camera": f.camera, "session": f.session})]
        out = []
        key = (f.session, f.camera, f.pattern, f.polarization)
        if key in self.pending:
            self.counts["duplicates"] += 1
            out.append(Log("warning", "separator.duplicate", f"second {f.polarization} frame for {f.camera}/"
                           f"{f.pattern} (step {f.step}); keeping the newer", {"camera": f.camera, "session": f.session}))
        self.pending[key] = f
        other = (f.session, f.camera, f.pattern, "parallel" if f.polarization == "cross" else "cross")
        if other not in self.pending:
            return out + self._limit(f.session)
        cross = self.pending.pop(key if f.polarization == "cross" else other)
        parallel = self.pending.pop(other if f.polarization == "cross" else key)
        cal = start.calibration
        try:
            sep = separate(cross, parallel, specular_leak=float(cal.get("specular_leak", 0.0)),
                           diffuse_leak=float(cal.get("diffuse_leak", 0.0)), exposure_rtol=self.config.exposure_rtol)
        except PairError as exc:
            self.counts["errors"] += 1
            return out + [Log("error", "separator.mismatch", str(exc), {"camera": f.camera, "session": f.session,
                                                                       "pattern": f.pattern,
                                                                       "steps": [cross.step, parallel.step]})]
        self.counts["pairs"] += 1
        return out + [PublishSeparated(SeparatedFrame(
            camera=f.camera, pattern=f.pattern, exposure_s=cross.exposure_s, units=sep.units,
            intrinsics=list(cross.intrinsics), pose=list(cross.pose), noise=sep.noise, specular=sep.specular,
            diffuse=sep.diffuse, saturated=sep.saturated, session=f.session,
            capture_ns=min(cross.capture_ns, parallel.capture_ns)))]

    def _limit(self, session: str) -> list:
        keys = [k for k in self.pending if k[0] == session]
        out = []
        while len(keys) > self.config.max_pending:
            f = self.pending.pop(keys.pop(0))
            self.counts["unpaired"] += 1
            out.append(Log("error", "separator.unpaired", f"dropping unpaired {f.polarization} frame {f.camera}/"
                           f"{f.pattern} (step {f.step}): too many pending", {"camera": f.camera, "session": session}))
        return out

    def _expire(self, session: str, why: str) -> list:
        out = []
        for k in [k for k in self.pending if k[0] == session]:
            f = self.pending.pop(k)
            self.counts["unpaired"] += 1
            out.append(Log("error", "separator.unpaired", f"{why}: {f.polarization} frame {f.camera}/{f.pattern} "
                           f"(step {f.step}) has no partner", {"camera": f.camera, "session": session,
                                                              "pattern": f.pattern}))
        return out
