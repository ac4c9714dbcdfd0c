"""Collecting a session's separated patterns per camera until the maps can be made: a pure state machine.

Events: :class:`SessionStarted`, :class:`PatternArrived` (a SeparatedFrame),
:class:`SessionEnded`, :class:`Computed` (the answer to a ``Compute``
action) and :class:`~nodes.runtime.machine.Tick`. Actions:
:class:`PrepareTable` (build or load the session's lookup table before its
frames arrive), :class:`Compute` (make and write the maps of one camera),
:class:`Stop` and :class:`~nodes.runtime.machine.Log`.

* A camera's maps are computed as soon as every pattern of the session is
  in; frames arriving before their SessionStart are held (``start_wait_s``).
* A SessionEnd says which steps every camera delivered
  (:func:`messages.types.delivered_frames`): once every pattern it implies
  is in, the session closes :data:`SETTLE_S` after the last one; while some
  are still on their way (a busy separator), it waits up to ``end_grace_s``
  after the last pattern or end received. Closing gives each camera still
  collecting what its patterns allow (partial maps, ``missing`` named), or
  an error if it has no ``full``.
* With ``exit_when_idle_s`` (replays) the node stops once every session it
  saw is closed, nothing waits for its start, and nothing has arrived for
  that long (a replay of a recording with no usable session ends too).
* A session whose patterns measure no moments (a calibration sequence,
  ``led:K``) or that was photographed in one polarization state is
  announced once and not mapped; its frames are ignored.
* Outcomes per session and camera are kept for the ``result`` command.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lightstage.messages.layouts import Layout, LayoutError
from lightstage.messages.patterns import PatternError, moments_of
from lightstage.messages.types import SeparatedFrame, SessionEnd, SessionStart, delivered_frames
from lightstage.nodes.runtime.machine import Log, Tick
from lightstage.nodes.runtime.sessions import EarlyMessages

MAX_SESSIONS = 4  # sessions whose start (layout, patterns) is kept
MAX_DONE = 64
MAX_RESULTS = 32
SETTLE_S = 1.0  # after the last expected pattern


@dataclass(frozen=True)
class SessionStarted:
    start: SessionStart


@dataclass(frozen=True)
class PatternArrived:
    frame: SeparatedFrame


@dataclass(frozen=True)
class SessionEnded:
    end: SessionEnd


@dataclass(frozen=True)
class Computed:
    session: str
    camera: str
    outcome: dict  # {"folder", "complete", "missing"} or {"error"}


@dataclass(frozen=True)
class PrepareTable:
    session: str
    layout: Layout
    patterns: tuple[str, ...]
    bit_depth: int


@dataclass(frozen=True)
class Compute:
    session: str
    camera: str
    start: SessionStart
    layout: Layout
    frames: dict  # pattern -> SeparatedFrame


@dataclass(frozen=True)
class Stop:
    reason: str


@dataclass
class CollectConfig:
    start_wait_s: float = 10.0
    end_grace_s: float = 30.0
    exit_when_idle_s: float = 0.0
    hold_max_bytes: int = 2 << 30


@dataclass
class _Closing:
    end: SessionEnd
    expected: set  # (camera, pattern) whose both polarizations the end says were delivered
    last: float  # when the end or the session's last pattern arrived


@dataclass
class Collector:
    config: CollectConfig
    sessions: dict[str, tuple[SessionStart, Layout]] = field(default_factory=dict)
    frames: dict[tuple[str, str], dict[str, SeparatedFrame]] = field(default_factory=dict)
    done: dict[tuple[str, str], None] = field(default_factory=dict)  # insertion-ordered: oldest first
    open_sessions: set[str] = field(default_factory=set)  # started, not yet closed
    closing: dict[str, _Closing] = field(default_factory=dict)  # sessions whose end arrived
    results: dict[str, dict] = field(default_factory=dict)  # session -> camera -> outcome
    computing: set[tuple[str, str]] = field(default_factory=set)  # (session, camera): Compute sent, no Computed yet
    unmapped: dict[str, None] = field(default_factory=dict)  # calibration sequences seen (latest few)
    computed: int = 0
    unknown: int = 0
    last_activity: float = 0.0
    idle_due: float | None = None

    def __post_init__(self):
        self.early = EarlyMessages(self.config.start_wait_s, max_bytes=self.config.hold_max_bytes)

    def _close_at(self, session: str) -> float:
        c = self.closing[session]
        have = {(cam, pat) for (s, cam), pats in self.frames.items() if s == session for pat in pats}
        done = {cam for (s, cam) in self.done if s == session}
        waiting = {(cam, pat) for cam, pat in c.expected if cam not in done and (cam, pat) not in have}
        return c.last + (self.config.end_grace_s if waiting else min(SETTLE_S, self.config.end_grace_s))

    def deadline(self) -> float | None:
        times = [self._close_at(s) for s in self.closing]
        for d in (self.early.deadline(), self.idle_due):
            if d is not None:
                times.append(d)
        return min(times, default=None)

    def handle(self, event, now: float) -> list:
        if self.config.exit_when_idle_s > 0 and not isinstance(event, Tick):
            self.last_activity = now
            self.idle_due = now + self.config.exit_when_idle_s
        elif self.config.exit_when_idle_s > 0 and self.idle_due is None:
            self.idle_due = now + self.config.exit_when_idle_s  # the first wake-up: nothing has come yet
        if isinstance(event, SessionStarted):
            return self._start(event.start, now)
        if isinstance(event, PatternArrived):
            return self._frame(event.frame, now)
        if isinstance(event, SessionEnded):
            # Frames travel camera -> separator -> here while SessionEnd comes straight from the
            # lights: the ones it says were delivered may still be on their way.
            end = event.end
            if end.session not in self.sessions:
                return [self._unknown(m, why) for m, why in self.early.hold(end.session, end, now)]
            if end.session in self.unmapped:
                return []
            start, _ = self.sessions[end.session]
            pairs = delivered_frames(start, end)
            expected = {(cam, pat) for cam, pat, _ in pairs
                        if all((cam, pat, pol) in pairs for pol in start.polarizations)}
            if end.session in self.closing:  # a second end (a replay's correction): a smaller claim wins
                self.closing[end.session].expected &= expected
            else:
                self.closing[end.session] = _Closing(end, expected, now)
            return []
        if isinstance(event, Computed):
            self.computing.discard((event.session, event.camera))
            self._result(event.session, event.camera, event.outcome)
            if "error" not in event.outcome:
                self.computed += 1
            return []
        if isinstance(event, Tick):
            return self._tick(now)
        raise TypeError(f"the collector takes no {type(event).__name__} event")

    # ------------------------------------------------------------ transitions

    def _start(self, start: SessionStart, now: float) -> list:
        try:
            layout = Layout.from_dict(start.layout)
        except LayoutError as exc:
            return [Log("error", "roughness.bad_session", f"session {start.session}: {exc}",
                        {"session": start.session})]
        self.sessions[start.session] = (start, layout)
        try:
            mapped = bool(moments_of(start.patterns)) and set(start.polarizations) == {"cross", "parallel"}
        except PatternError:
            mapped = False
        if not mapped:
            self.unmapped[start.session] = None
            while len(self.unmapped) > MAX_DONE:
                self.unmapped.pop(next(iter(self.unmapped)))
            self.early.release(start.session)
            return [Log("info", "roughness.not_mapped", f"session {start.session} ({start.pattern_set}, "
                        f"{'/'.join(start.polarizations)}) measures no reflectance moments: no maps (a calibration "
                        f"sequence)", {"session": start.session})]
        self.open_sessions.add(start.session)
        out = [PrepareTable(start.session, layout, tuple(start.patterns), start.bit_depth)]
        while len(self.sessions) > MAX_SESSIONS:
            self.sessions.pop(next(iter(self.sessions)))
        for m in self.early.release(start.session):
            out += self.handle(SessionEnded(m), now) if isinstance(m, SessionEnd) else self._frame(m, now)
        return out

    def _unknown(self, f, why: str) -> Log:
        if isinstance(f, SessionEnd):
            return Log("debug", "roughness.unknown_end", f"SessionEnd of session {f.session!r}, which never started "
                       f"here ({why})", {"session": f.session})
        self.unknown += 1
        return Log("error", "roughness.unknown_session", f"separated frame {f.camera}/{f.pattern} of session "
                   f"{f.session!r}, which never started here ({why})", {"session": f.session, "camera": f.camera})

    def _frame(self, f: SeparatedFrame, now: float) -> list:
        if f.session not in self.sessions:
            return [self._unknown(m, why) for m, why in self.early.hold(f.session, f, now)]
        if f.session in self.unmapped:
            return []
        start, _ = self.sessions[f.session]
        key = (f.session, f.camera)
        if f.session in self.closing:
            self.closing[f.session].last = now
        if key in self.done:
            return [Log("warning", "roughness.late_frame", f"{f.camera}/{f.pattern} arrived after the maps of "
                        f"session {f.session} were made; ignored", {"session": f.session, "camera": f.camera})]
        bucket = self.frames.setdefault(key, {})
        bucket[f.pattern] = f
        if set(start.patterns) <= set(bucket):
            return self._compute(key)
        return []

    def _compute(self, key: tuple[str, str]) -> list:
        session, camera = key
        start, layout = self.sessions[session]
        frames = self.frames.pop(key, {})
        self._mark_done(key)
        self.computing.add(key)
        return [Compute(session, camera, start, layout, frames)]

    def _mark_done(self, key) -> None:
        self.done[key] = None
        while len(self.done) > MAX_DONE:
            self.done.pop(next(iter(self.done)))

    def _tick(self, now: float) -> list:
        out = [self._unknown(f, why) for f, why in self.early.expire(now)]
        for session in [s for s in self.closing if self._close_at(s) <= now]:
            out += self._close(self.closing.pop(session).end, now)
        if self.idle_due is not None and now >= self.idle_due:
            idle = now - self.last_activity
            if not self.open_sessions and not self.computing and not len(self.early) \
                    and idle >= self.config.exit_when_idle_s - 1e-3:
                self.idle_due = None
                out += [Log("info", "roughness.idle", f"every session done ({self.computed} maps); stopping"),
                        Stop("idle")]
            else:  # still busy: look again later
                self.idle_due = now + self.config.exit_when_idle_s
        return out

    def _close(self, end: SessionEnd, now: float) -> list:
        self.open_sessions.discard(end.session)
        self.last_activity = now
        if end.session not in self.sessions:
            return []
        start, _ = self.sessions[end.session]
        out = []
        for camera in start.cameras:
            key = (end.session, camera)
            if key in self.done:
                continue
            got = self.frames.get(key, {})
            missing = [p for p in start.patterns if p not in got]
            out.append(Log("error", "roughness.missing_patterns", f"session {end.session} ({end.status}) camera "
                           f"{camera}: missing patterns {', '.join(missing)}; computing what the others allow",
                           {"session": end.session, "camera": camera, "missing": missing}))
            if "full" in got:
                out += self._compute(key)
            else:
                self.frames.pop(key, None)
                self._mark_done(key)
                self._result(end.session, camera, {"error": "no 'full' pattern: no map can be computed"})
                out.append(Log("error", "roughness.no_maps", f"session {end.session} camera {camera}: without "
                               f"'full' no map can be computed", {"session": end.session, "camera": camera}))
        return out

    def _result(self, session: str, camera: str, outcome: dict) -> None:
        self.results.setdefault(session, {})[camera] = outcome
        while len(self.results) > MAX_RESULTS:
            self.results.pop(next(iter(self.results)))
