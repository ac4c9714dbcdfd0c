"""Camera node process (``python -m nodes.camera``).

Subscribes ``session`` (SessionStart) and ``state`` (LightState); publishes
``frames`` (Frame) and ``notices`` (FrameNotice: ready or not for each
session, then ok or error for each state it captures for).

For each light state it takes one photograph, or an exposure set (HDR:
``exposures`` given, or ``auto_exposure``), exposed from the moment the LEDs
have settled: the state is announced as they latch, and the first exposure
starts the session's ``settle_s`` after that latch. Once they are taken it
publishes one FrameNotice (the lights move on), then, when the next state
comes (or ``FRAMES_AFTER_NOTICE_S`` later), every photograph as a Frame
(``bracket`` i of ``brackets``). Frames of 8-bit
cameras with a ``response_curve`` are linearised (float32). The first frame
of every session is checked for linearity (``linearity.py``); the verdict,
logged, is stamped on every frame of the session so the maps can say it.

A camera that falls behind (a slow session preparation, a long exposure)
finds light states queued that the lights have since left: the light
controller re-announces a step it timed out on, and moves on as soon as one
frame for it arrives. Capturing for such a state would photograph the
current lights under an old tag, so the node captures only for the newest
step of the session it prepared: a state for a step it has already
delivered, or for an earlier session, is skipped, counted and logged.

A session is prepared (the backend's ``begin_session``: the simulator renders
the session there, seconds to minutes at 2048^2) on the node's worker thread;
meanwhile the node says every ``PREPARING_NOTICE_S`` that it is still
preparing (a FrameNotice READY with status "preparing" and how far it got, and
a ``camera.progress`` log line), so the light controller keeps waiting, and
light states that arrive meanwhile are captured, in order, once it is ready.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from lightstage.messages.colour import channel_mean
from lightstage.messages.geometry import distortion_coefficients, flat
from lightstage.messages.rig import RigError, load_rig
from lightstage.messages.types import Frame, FrameNotice, LightState, SessionStart
from lightstage.messages.wire import EncodeError
from lightstage.nodes.runtime import NodeLogic, main
from .backends import BACKENDS, CameraUnavailable, CaptureFailed, Shot
from .exposure import next_exposure
from .linearity import assess
from .native_log import native_output
from .response import ResponseCurve, ResponseError
from .spec import SPEC

PREPARING_NOTICE_S = 2.0


#: How long a step's frames wait after its notice for the next state (the lights have moved on: they are sent
#: then, and travel while the LEDs settle); the session's last step waits this long. Sent at once, 16 MB moving
#: through two processes' I/O threads took the CPUs the notice needed on its way to the lights (that way took
#: ~0.7 ms longer on 2 cores). Longer than the state takes to come back (~2 ms), so that the node loop's last
#: millisecond before a timer, which it spins to be on time, rarely falls on that way.
FRAMES_AFTER_NOTICE_S = 0.005


class CameraNode(NodeLogic):
    def on_start(self):
        self.error = ""
        if self.params["rig"]:
            try:
                self.params = self._from_rig(self.params)
            except (RigError, ValueError) as exc:
                self.params = dict(self.params, rig="")
                self.error = f"rig file: {exc}"
        try:
            distortion_coefficients(self.params["distortion"])
        except ValueError as exc:
            self.params = dict(self.params, distortion=[])
            self.error = self.error or f"distortion parameter: {exc}"
        self.backend = BACKENDS[self.params["backend"]](self.params, self.ctx.name)
        self.K, self.pose = self.backend.geometry()
        self.available = False
        self.frames_sent = 0
        self.frames_not_sent = 0
        self.unsent: deque = deque()  # (state, shots, linearity) whose notice is out, their frames not yet
        self.send_timer = None
        self.failures = 0
        self.stale_states = 0
        self.session = ""  # the session prepared last
        self.delivered_step = -1  # the highest step of it delivered
        self.earlier_sessions: deque[str] = deque(maxlen=64)
        self.black_level = self.params["black_level"]
        self.linearity: str | None = None  # this session's verdict, from its first frame
        self.preparing: dict | None = None  # session, stage, done, total while a session is being prepared
        self.settle_s = 0.0  # the session's: the most a clock across hosts may be off
        self._held: list[tuple[LightState, object]] = []  # light states (and their meta) that came while preparing
        self.ctx.call_every(PREPARING_NOTICE_S, self._say_preparing)
        self.response = None
        if self.error:
            self.ctx.log.error("camera.unavailable", self.error)
            self.ctx.set_health(False, self.error)
            return
        if self.params["response_curve"]:
            try:
                self.response = ResponseCurve.load(self.params["response_curve"])
            except ResponseError as exc:
                self.error = f"response curve: {exc}"
                self.ctx.log.error("camera.unavailable", self.error)
                self.ctx.set_health(False, self.error)
                return
        self._open()

    def _from_rig(self, params: dict) -> dict:
        """The parameters with this camera's entry of the rig file in place of size, geometry and response."""
        rig = load_rig(params["rig"])
        cam = rig.camera(self.ctx.name)
        response = rig.response_path(self.ctx.name)
        out = dict(params, width=cam.size[0], height=cam.size[1], intrinsics=list(cam.intrinsics),
                   pose=list(cam.pose), distortion=list(cam.distortion))
        if response is not None:
            out["response_curve"] = str(response)
        self.ctx.log.info("camera.rig", f"geometry from rig {rig.name} ({params['rig']}, hash {rig.hash})")
        return out

    def _open(self) -> bool:
        if self.error.startswith(("response curve", "rig file", "distortion")):
            return False
        t0 = time.monotonic()
        try:
            with native_output(self._native_line, self.backend.name):  # depthai/pylon print on fds 1, 2
                info = self.backend.open()
        except CameraUnavailable as exc:
            self.available, self.error = False, str(exc)
            self.ctx.log.error("camera.unavailable", f"{exc} ({time.monotonic() - t0:.1f} s)",
                               backend=self.backend.name)
            self.ctx.set_health(False, self.error)
            return False
        self.available, self.error = True, ""
        self.ctx.set_health(True)
        self.K, self.pose = self.backend.geometry()  # the open camera may say its image size
        self.ctx.log.info("camera.ready", f"{self.backend.name} camera open", **{k: str(v) for k, v in info.items()})
        if self.params["backend"] == "depthai" and self.params["depthai_output"] == "isp" and self.response is None:
            self.ctx.log.warning("camera.nonlinear", "depthai_output: isp publishes the OAK's tone-mapped 8-bit "
                                 "output: its maps are flagged nonlinear (use raw, or give a response_curve)")
        return True

    def _native_line(self, level: str, source: str, text: str) -> None:
        self.ctx.log.log(level, "camera.native", text, library=source)

    def on_message(self, port, msg, meta):
        self._send_frames()  # the lights have moved on (a state) or something else comes first: frames go out now
        if isinstance(msg, SessionStart):
            if not self.available:
                self._open()
            if self.session and self.session != msg.session:
                self.earlier_sessions.append(self.session)
            self.session, self.delivered_step = msg.session, -1
            self.settle_s = msg.settle_s
            self._prepare(msg)
        elif isinstance(msg, LightState):
            if self.preparing is not None:
                self._held.append((msg, meta))
                return
            stale = self._stale(msg)
            if stale:
                self.stale_states += 1
                self.ctx.log.warning("camera.stale_state", f"skipped step {msg.step} ({msg.pattern}, "
                                     f"{msg.polarization}, attempt {msg.attempt}) of session {msg.session}: {stale}",
                                     session=msg.session, step=msg.step, skipped=self.stale_states)
                return
            self._capture(msg, self.ctx.clock(meta.source) if meta is not None else (0, 0))

    def _prepare(self, start: SessionStart) -> None:
        """Get ready for a session on the worker thread, then tell the light controller (FrameNotice READY)."""
        self.linearity = None
        if not self.available:
            self._ready_notice(start.session, self.error or "camera not open")
            return
        t0 = time.monotonic()
        measure_black = self.params["black_level"] < 0
        self.preparing = {"session": start.session, "stage": "starting", "done": 0, "total": 1}

        def report(stage: str, done: int, total: int) -> None:  # worker thread: one assignment
            self.preparing = {"session": start.session, "stage": stage, "done": done, "total": total}

        def work():
            self.backend.begin_session(start, progress=report)
            if measure_black:  # the lights are off until every camera is ready
                return float(np.median(self.backend.dark_frame()))
            return None

        def done(black, error) -> None:
            if self.preparing is not None and self.preparing["session"] == start.session:
                self.preparing = None  # (a later session's preparation, queued behind this one, goes on)
            detail = ""
            if isinstance(error, (CaptureFailed, CameraUnavailable, ValueError, KeyError)):
                detail = f"cannot prepare for session {start.session}: {error}"
            elif error is not None:
                detail = f"cannot prepare for session {start.session}: {type(error).__name__}: {error}"
            if detail:
                self.ctx.log.error("camera.session_failed", detail, session=start.session)
            else:
                if black is not None:
                    self.black_level = black
                    self.ctx.log.info("camera.black_level", f"black level {black:g} DN from a dark frame",
                                      session=start.session, black_level=black)
                self.ctx.log.info("camera.session", f"prepared for session {start.session} in "
                                  f"{time.monotonic() - t0:.2f} s", session=start.session)
            self._ready_notice(start.session, detail)
            if self.preparing is None:
                held, self._held = self._held, []
                for state, meta in held:
                    self.on_message("state", state, meta)

        self.ctx.run_in_background(work, done)

    def _ready_notice(self, session: str, detail: str, status: str | None = None) -> None:
        self.ctx.publish("notices", FrameNotice(camera=self.ctx.name, step=FrameNotice.READY, pattern="",
                                                polarization="", status=status or ("error" if detail else "ok"),
                                                detail=detail, frame_seq=-1, session=session,
                                                capture_ns=time.time_ns()))

    def _say_preparing(self) -> None:
        pr = self.preparing
        if pr is None:
            return
        how = f"{pr['stage']} {pr['done']}/{pr['total']}"
        self._ready_notice(pr["session"], how, status="preparing")
        self.ctx.log.info("camera.progress", f"preparing session {pr['session']}: {how}", session=pr["session"],
                          stage=pr["stage"], done=pr["done"], total=pr["total"])

    def _stale(self, state: LightState) -> str:
        """Why a light state is no longer the lights' (empty: capture for it)."""
        if state.session in self.earlier_sessions:
            return f"a later session ({self.session}) has started"
        if state.session == self.session and state.step <= self.delivered_step:
            return f"step {self.delivered_step} is delivered already"
        return ""

    def _shots(self, state: LightState, settled_mono: float) -> list[Shot]:
        """The photographs of one light state: one, a fixed exposure set, or an automatic one."""
        p = self.params
        if p["exposures"]:
            return [self._shot(state, settled_mono, float(t), i) for i, t in enumerate(p["exposures"])]
        shots = [self._shot(state, settled_mono, None, 0)]
        while p["auto_exposure"]:
            s0 = shots[0]
            t = next_exposure([(s.exposure_s, s.image) for s in shots], black=s0.black_level, white=s0.white_level,
                              e_per_dn=s0.noise.get("e_per_dn", 0.0), read_noise_dn=s0.noise.get("read_noise_dn", 0.0),
                              ratio=p["bracket_ratio"], max_brackets=p["max_brackets"])
            if t is None:
                break
            shots.append(self._shot(state, settled_mono, t, len(shots)))
        return shots

    def _shot(self, state, settled_mono: float, exposure_s, bracket: int) -> Shot:
        shot = self.backend.capture(state, settled_mono, exposure_s, bracket)
        if self.params["mono"] and shot.image.ndim == 3:
            dtype = shot.image.dtype
            grey = channel_mean(shot.image)
            shot.image = np.rint(grey).astype(dtype) if dtype.kind == "u" else grey.astype(dtype)
        if self.params["black_level"] < 0:  # measured on a dark frame as this backend delivers it (binned too)
            shot.black_level = self.black_level
        if self.params["linearity"] != "auto":
            shot.linearity = self.params["linearity"]
        if self.response is not None and shot.image.dtype == np.uint8:
            shot.image = self.response.apply(shot.image)
            shot.black_level, shot.white_level = 0.0, self.response.white
            shot.noise = shot.noise or self.response.noise_model()  # rounding to 8 bits, in linear units
            shot.linearity = "linearised"
        return shot

    def _check(self, shot: Shot, session: str) -> str:
        """This session's linearity verdict, decided on its first frame."""
        if self.linearity is None:
            self.linearity, findings = assess(shot.image, shot.linearity)
            level = "warning" if self.linearity in ("nonlinear", "unknown") or findings else "info"
            self.ctx.log.log(level, "camera.linearity", f"session {session}: {self.linearity}"
                             + (f": {'; '.join(findings)}" if findings else ""), session=session,
                             linearity=self.linearity, findings=findings)
        return self.linearity

    def _capture(self, state: LightState, clock: tuple[int, int] = (0, 0)):
        # The latch stamp is wall-clock, of the light controller's host (``clock`` = its offset ahead of ours and
        # how well that is known: a graph across hosts measures it); frame timestamps are on our monotonic clock.
        offset_ns, uncertainty_ns = clock
        latch_mono = time.monotonic() - (time.time_ns() - (state.capture_ns - offset_ns)) / 1e9
        try:
            if not self.available:
                raise CameraUnavailable(self.error or "camera not open")
            if uncertainty_ns > self.settle_s * 1e9:
                raise CaptureFailed(f"the light controller's clock is known only to +-{uncertainty_ns / 1e6:.3f} ms, "
                                    f"more than the settle time {self.settle_s * 1e3:.3f} ms: a frame cannot be paired "
                                    f"with its light state")
            # the state comes as the LEDs latch: they show it settle_s later, and no exposure may start before
            shots = self._shots(state, latch_mono + self.settle_s)
        except (CaptureFailed, CameraUnavailable) as exc:
            self.failures += 1
            if isinstance(exc, CameraUnavailable):
                self.available, self.error = False, str(exc)
            self.ctx.log.error("camera.capture_failed", str(exc), step=state.step, pattern=state.pattern,
                               session=state.session)
            self.ctx.publish("notices", FrameNotice(camera=self.ctx.name, step=state.step, pattern=state.pattern,
                                                    polarization=state.polarization, status="error", detail=str(exc),
                                                    frame_seq=-1, session=state.session, capture_ns=time.time_ns()))
            return
        linearity = self._check(shots[0], state.session)
        if state.session == self.session:
            self.delivered_step = max(self.delivered_step, state.step)
        # The photographs are taken: say so first, so that the lights move on, then send them (megabytes each)
        # once the next state has come or FRAMES_AFTER_NOTICE_S passed, while the LEDs settle.
        self.ctx.publish("notices", FrameNotice(camera=self.ctx.name, step=state.step, pattern=state.pattern,
                                                polarization=state.polarization, status="ok", detail="",
                                                frame_seq=self.ctx.next_seq("frames") + len(shots) - 1 +
                                                sum(len(held) for _, held, _ in self.unsent),
                                                session=state.session, capture_ns=shots[0].capture_ns))
        self.unsent.append((state, shots, linearity))
        if self.send_timer is None:
            self.send_timer = self.ctx.call_later(FRAMES_AFTER_NOTICE_S, self._send_frames)

    def _send_frames(self) -> None:
        """Publish the frames of the steps whose notices are out, in order (the reliable socket loses none)."""
        if self.send_timer is not None:
            self.send_timer.cancel()
            self.send_timer = None
        while self.unsent:
            state, shots, linearity = self.unsent.popleft()
            self._publish_frames(state, shots, linearity)

    def _publish_frames(self, state: LightState, shots: list[Shot], linearity: str) -> None:
        for i, shot in enumerate(shots):
            try:
                self.ctx.publish("frames", Frame(
                    camera=self.ctx.name, pattern=state.pattern, polarization=state.polarization, step=state.step,
                    exposure_s=shot.exposure_s, gain=shot.gain, black_level=shot.black_level,
                    white_level=shot.white_level, bit_depth=shot.bit_depth, intrinsics=flat(self.K),
                    pose=flat(self.pose), distortion=[float(x) for x in self.params["distortion"]],
                    noise=shot.noise, radiance_scale=shot.radiance_scale, backend=self.backend.name,
                    image=shot.image, linearity=linearity, bracket=i, brackets=len(shots), session=state.session,
                    capture_ns=shot.capture_ns))
            except EncodeError as exc:  # a backend's photograph the wire cannot carry: counted, said, not lost silently
                self.frames_not_sent += 1
                self.ctx.log.error("camera.frame_not_sent", f"step {state.step} ({state.pattern}, {state.polarization}"
                                   f"), bracket {i}: {exc}", session=state.session, step=state.step,
                                   not_sent=self.frames_not_sent)
                continue
            self.frames_sent += 1

    def on_stop(self):
        self._send_frames()
        if hasattr(self, "backend"):
            self.backend.close()

    def stats_extra(self):
        return {"frames_sent": getattr(self, "frames_sent", 0), "frames_not_sent": getattr(self, "frames_not_sent", 0),
                "failures": getattr(self, "failures", 0),
                "stale_states": getattr(self, "stale_states", 0),
                "available": getattr(self, "available", False), "linearity": getattr(self, "linearity", None) or "",
                # sim, realtime: photographs computed later than the simulated sensor would have delivered them
                "late_frames": getattr(getattr(self, "backend", None), "late_frames", 0)}


if __name__ == "__main__":
    main(SPEC, CameraNode)
