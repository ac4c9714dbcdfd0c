"""The capture session as a pure state machine: events in, actions out (``nodes/runtime/machine.py``).

One session shows every (polarization, pattern) step in order::

    idle --Start--> preparing --every camera Ready--> showing --Shown--> exposing
         --every camera Delivered--> showing (next step) ... --last step--> idle
         --error, or no frame settle_s + frame_timeout_s after the latch--> showing (same step, attempt 1) or abort

* **preparing**: the SessionStart is out; the lights stay dark until every
  camera has answered it (``Ready``). A camera that takes long to prepare
  says so now and then (``Ready`` with ``preparing``); one that is silent for
  ``ready_timeout_s`` (0: do not wait, for cameras that never answer) aborts
  the session.
* **showing**: the device was asked to show the step (action ``Show``); its
  answer is ``Shown`` (latch time) or ``ShowFailed``.
* **exposing**: the state is announced at once (``PublishState``, stamped
  with the latch); each camera starts its exposure ``settle_s`` after the
  latch (it has the settle time from the SessionStart), so the state's way
  to the cameras overlaps the settle time instead of following it. Waiting
  for every camera's frame of this step, for at most ``settle_s +
  frame_timeout_s`` after the latch; a camera's error or the timeout retries
  the step once, a second failure aborts the session.

Every end (complete or aborted) turns the lights off (``LightsOff``) and
publishes a SessionEnd (``PublishEnd``); the outcome is kept for the
``result`` command (:meth:`Sequencer.result`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lightstage.messages.names import session_id_problem
from lightstage.nodes.runtime.machine import Log, Tick

MAX_RESULTS = 32


# ---------------------------------------------------------------- events


@dataclass(frozen=True)
class Start:
    session: str
    steps: tuple[tuple[str, str], ...]  # (polarization, pattern), in capture order
    cameras: tuple[str, ...]
    rerun_of: str = ""  # the session this one captures again (it was aborted by a restart)


@dataclass(frozen=True)
class Ready:
    """A camera's answer to the SessionStart (a FrameNotice of step -1). ``source`` and ``pub_id`` are the
    publisher's (header) name and process instance: a camera answers for itself only."""

    session: str
    camera: str
    ok: bool
    detail: str = ""
    source: str | None = None  # None: the camera itself (tests without headers)
    pub_id: int = 0
    preparing: bool = False  # not an answer yet: still preparing (``detail`` says how far)


@dataclass(frozen=True)
class Delivered:
    """A camera's receipt for one step (a FrameNotice of step >= 0); ``source``, ``pub_id`` as for Ready."""

    session: str
    camera: str
    step: int
    ok: bool
    detail: str = ""
    source: str | None = None
    pub_id: int = 0


@dataclass(frozen=True)
class Shown:
    latched_ns: int


@dataclass(frozen=True)
class ShowFailed:
    error: str


@dataclass(frozen=True)
class DeviceLost:
    error: str


@dataclass(frozen=True)
class Abort:
    reason: str


@dataclass(frozen=True)
class PeerRestarted:
    """A node that holds session state (it subscribes to the sessions) was restarted: ``how`` it ended."""

    node: str
    how: str


# ---------------------------------------------------------------- actions


@dataclass(frozen=True)
class PublishStart:
    session: str
    cameras: tuple[str, ...]
    steps: int


@dataclass(frozen=True)
class Show:
    session: str
    step: int
    pattern: str
    polarization: str
    attempt: int


@dataclass(frozen=True)
class PublishState:
    session: str
    step: int
    steps_total: int
    pattern: str
    polarization: str
    attempt: int
    latched_ns: int


@dataclass(frozen=True)
class LightsOff:
    why: str


@dataclass(frozen=True)
class PublishEnd:
    session: str
    status: str  # "complete" | "aborted"
    reason: str
    steps_total: int
    steps_done: int
    frames_expected: int
    frames_received: int
    retries: int


@dataclass(frozen=True)
class Rerun:
    """Capture session ``of`` again as ``session`` (``ID.r1``, ``ID.r2``...): a restart mid-session lost what it
    held. The result of ``of`` names ``session`` at once, so a waiting ``capture`` follows it."""

    of: str
    session: str
    steps: tuple[tuple[str, str], ...]
    cameras: tuple[str, ...]


@dataclass(frozen=True)
class Refuse:
    """The request cannot be taken (the command fails with this text)."""

    text: str


# ---------------------------------------------------------------- the machine


@dataclass
class Timing:
    settle_s: float = 0.0
    frame_timeout_s: float = 20.0
    ready_timeout_s: float = 120.0
    reruns: int = 1  # times a session aborted by a restart is captured again


@dataclass
class _Session:
    id: str
    steps: tuple[tuple[str, str], ...]
    cameras: tuple[str, ...]
    step: int = 0
    attempt: int = 0
    ready: set = field(default_factory=set)
    heard: dict = field(default_factory=dict)  # camera -> when it last said it is preparing (or the start)
    delivered: set = field(default_factory=set)
    frames_received: int = 0
    retries: int = 0
    latched_ns: int = 0
    publishers: dict = field(default_factory=dict)  # camera -> pub_id of the process that answered for it
    rerun_of: str = ""
    generation: int = 0  # how many reruns led to this one

    @property
    def current(self) -> tuple[str, str]:
        return self.steps[self.step]


class Sequencer:
    """See the module docstring. ``state`` is one of idle, preparing, showing, exposing."""

    def __init__(self, timing: Timing):
        self.timing = timing
        self.state = "idle"
        self.session: _Session | None = None
        self.results: dict[str, dict] = {}  # recent sessions' outcomes, oldest first
        self.sessions_run = 0
        self.refused_notices = 0  # notices not from the camera they name, or from another process of it
        self._due: float | None = None

    # ------------------------------------------------------------ queries

    def deadline(self) -> float | None:
        return self._due

    def result(self, session: str) -> dict | None:
        """The outcome of a recent session, ``{"status": "running", ...}`` while it runs, None if unknown."""
        s = self.session
        if s is not None and s.id == session:
            return {"status": "running", "step": s.step}
        return self.results.get(session)

    # ------------------------------------------------------------ events

    def handle(self, event, now: float) -> list:
        handler = getattr(self, f"_on_{type(event).__name__}", None)
        if handler is None:
            raise TypeError(f"the sequencer takes no {type(event).__name__} event")
        return handler(event, now)

    def _on_Start(self, ev: Start, now: float) -> list:
        if self.session is not None:
            return [Refuse(f"session {self.session.id} is still running")]
        if problem := session_id_problem(ev.session):
            return [Refuse(problem)]
        if ev.session in self.results:
            return [Refuse(f"session {ev.session} has run already: give a new id")]
        if not ev.steps:
            return [Refuse("a session needs at least one step")]
        s = self.session = _Session(ev.session, tuple(ev.steps), tuple(ev.cameras), rerun_of=ev.rerun_of)
        if ev.rerun_of in self.results:
            s.generation = self.results[ev.rerun_of].get("generation", 0) + 1
        out = [PublishStart(s.id, s.cameras, len(s.steps)),
               Log("info", "lights.session_start", f"session {s.id}: {len(s.steps)} steps", {"session": s.id})]
        if self.timing.ready_timeout_s and s.cameras:  # dark until every camera answered the SessionStart
            self.state = "preparing"
            s.heard = {c: now for c in s.cameras}
            self._started_preparing = now
            self._due = now + self.timing.ready_timeout_s
            return out
        return out + self._show()

    def _authentic(self, ev, bind: bool) -> Log | None:
        """Why a notice is not the named camera's own (None: it is). The first notice that counts (its answer
        to the SessionStart, with ``bind``) fixes which process instance speaks for the camera."""
        s = self.session
        source = ev.camera if ev.source is None else ev.source
        bound = s.publishers.setdefault(ev.camera, ev.pub_id) if bind and source == ev.camera else \
            s.publishers.get(ev.camera, ev.pub_id)
        if source == ev.camera and bound == ev.pub_id:
            return None
        self.refused_notices += 1
        why = (f"published by {source!r}" if source != ev.camera else
               "from another process than the one that answered the SessionStart")
        return Log("warning", "lights.forged_notice", f"notice for camera {ev.camera} refused: {why}",
                   {"camera": ev.camera, "source": source, "refused": self.refused_notices})

    def _on_Ready(self, ev: Ready, now: float) -> list:
        s = self.session
        if s is None or ev.session != s.id:
            return []  # a late answer of an earlier session
        if ev.camera not in s.cameras:
            return [self._unexpected(ev.camera)]
        if (forged := self._authentic(ev, bind=self.state == "preparing")) is not None:
            return [forged]
        if self.state != "preparing":
            return []  # a late answer (ready_timeout_s 0, or after the lights came on)
        if ev.preparing:
            if ev.camera in s.ready:
                return []
            first = s.heard[ev.camera] <= self._started_preparing  # the camera logs its own progress after that
            s.heard[ev.camera] = now
            self._due = min(s.heard[c] for c in s.cameras if c not in s.ready) + self.timing.ready_timeout_s
            return [Log("info" if first else "debug", "lights.camera_preparing", f"session {s.id}: camera {ev.camera} is preparing"
                        + (f" ({ev.detail})" if ev.detail else ""), {"session": s.id, "camera": ev.camera})]
        if not ev.ok:
            return self._abort(f"camera {ev.camera} cannot take the session: {ev.detail}")
        s.ready.add(ev.camera)
        if s.ready >= set(s.cameras):
            return self._show()
        self._due = min(s.heard[c] for c in s.cameras if c not in s.ready) + self.timing.ready_timeout_s
        return []

    def _on_Delivered(self, ev: Delivered, now: float) -> list:
        s = self.session
        if s is None or ev.session != s.id:
            return []  # a late receipt of an earlier session
        if ev.camera not in s.cameras:
            return [self._unexpected(ev.camera)]
        current = ev.step == s.step and self.state == "exposing"
        if (forged := self._authentic(ev, bind=current)) is not None:
            return [forged]
        if not current:
            return []  # a late receipt of an earlier step
        if not ev.ok:
            return [Log("warning", "lights.camera_error", f"{ev.camera} failed step {s.step}: {ev.detail}",
                        {"camera": ev.camera, "step": s.step})] + self._retry_or_abort(
                f"camera {ev.camera} reported: {ev.detail}")
        if ev.camera not in s.delivered:
            s.delivered.add(ev.camera)
            s.frames_received += 1
        if s.delivered >= set(s.cameras):
            return self._advance()
        return []

    def _on_Shown(self, ev: Shown, now: float) -> list:
        if self.state != "showing":
            return []
        s = self.session
        s.delivered = set()
        s.latched_ns = ev.latched_ns
        self.state = "exposing"
        self._due = now + self.timing.settle_s + self.timing.frame_timeout_s
        pol, pattern = s.current
        return [PublishState(s.id, s.step, len(s.steps), pattern, pol, s.attempt, s.latched_ns)]

    def _on_ShowFailed(self, ev: ShowFailed, now: float) -> list:
        if self.state != "showing":
            return []
        pol, pattern = self.session.current
        return self._abort(f"light device failed at step {self.session.step} ({pattern}, {pol}): {ev.error}")

    def _on_DeviceLost(self, ev: DeviceLost, now: float) -> list:
        if self.session is None:
            return []
        return self._abort(f"light device lost: {ev.error}")

    def _on_Abort(self, ev: Abort, now: float) -> list:
        if self.session is None:
            return [Refuse("no session is running")]
        return self._abort(ev.reason)

    def _on_PeerRestarted(self, ev: PeerRestarted, now: float) -> list:
        s = self.session
        if s is None:
            return []
        out = self._abort(f"node {ev.node} restarted mid-session ({ev.how}): what it held of this session is lost")
        if s.generation < self.timing.reruns:
            root = s.id.rsplit(".r", 1)[0] if s.generation else s.id
            again = f"{root}.r{s.generation + 1}"
            self.results[s.id]["rerun"] = again
            out.append(Rerun(s.id, again, s.steps, s.cameras))
        return out

    def _on_Tick(self, ev: Tick, now: float) -> list:
        if self._due is None or now < self._due:
            return []
        s = self.session
        if self.state == "preparing":
            silent = sorted(c for c in s.cameras if c not in s.ready
                            and now >= s.heard[c] + self.timing.ready_timeout_s)
            prepared = [c for c in silent if s.heard[c] > self._started_preparing]
            if prepared:
                return self._abort(f"camera {', '.join(silent)} not ready for the session: silent for "
                                   f"{self.timing.ready_timeout_s} s while preparing (is its node running?)")
            return self._abort(f"camera {', '.join(silent)} not ready for the session within "
                               f"{self.timing.ready_timeout_s} s (is its node running?)")
        if self.state == "exposing":
            missing = sorted(set(s.cameras) - s.delivered)
            return self._retry_or_abort(f"no frame from {', '.join(missing)} within "
                                        f"{self.timing.frame_timeout_s} s of the lights settling")
        self._due = None
        return []

    # ------------------------------------------------------------ transitions

    def _unexpected(self, camera: str) -> Log:
        return Log("warning", "lights.unexpected_camera", f"notice from {camera}, not in {list(self.session.cameras)}",
                   {"camera": camera})

    def _show(self) -> list:
        s = self.session
        pol, pattern = s.current
        self.state = "showing"
        self._due = None
        return [Show(s.id, s.step, pattern, pol, s.attempt)]

    def _advance(self) -> list:
        s = self.session
        s.step += 1
        s.attempt = 0
        if s.step >= len(s.steps):
            return [LightsOff("session complete"),
                    Log("info", "lights.session_end", f"session {s.id} complete: {s.frames_received} frames, "
                        f"{s.retries} retries", {"session": s.id})] + self._end("complete", "")
        return self._show()

    def _retry_or_abort(self, why: str) -> list:
        s = self.session
        pol, pattern = s.current
        if s.attempt == 0:
            s.attempt = 1
            s.retries += 1
            return [Log("warning", "lights.retry", f"step {s.step} ({pattern}, {pol}): {why}; retrying once",
                        {"session": s.id, "step": s.step})] + self._show()
        return self._abort(f"step {s.step} ({pattern}, {pol}) failed twice: {why}")

    def _abort(self, reason: str) -> list:
        return [LightsOff("session aborted"),
                Log("error", "lights.session_aborted", reason, {"session": self.session.id})] + \
            self._end("aborted", reason)

    def _end(self, status: str, reason: str) -> list:
        s = self.session
        self.session = None
        self.state = "idle"
        self._due = None
        self.sessions_run += 1
        end = PublishEnd(s.id, status, reason, len(s.steps), s.step, len(s.steps) * len(s.cameras),
                         s.frames_received, s.retries)
        self.results[s.id] = {"status": status, "reason": reason, "frames_received": end.frames_received,
                              "frames_expected": end.frames_expected, "retries": s.retries,
                              "cameras": list(s.cameras), "generation": s.generation}
        while len(self.results) > MAX_RESULTS:
            self.results.pop(next(iter(self.results)))
        return [end]
