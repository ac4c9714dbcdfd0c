"""Light-controller node process (``python -m nodes.light_controller``).

The shell around :class:`~nodes.light_controller.sequencer.Sequencer`: it
opens the light device, turns commands and FrameNotices into the machine's
events, and carries out its actions (publish, show on the device, lights
off). See ``__init__.py`` for what the node subscribes to and publishes.
"""

from __future__ import annotations

import secrets
import time

from lightstage.messages.layouts import LayoutError, layout_from_spec
from lightstage.messages.patterns import ALL_SETS, PatternError, compile_program, pattern_set
from lightstage.messages.rig import RigError, load_rig
from lightstage.messages.types import FrameNotice, LightState, SessionEnd, SessionStart
from lightstage.nodes.runtime import CommandError, NodeLogic, main
from lightstage.nodes.runtime.machine import Driver
from . import sequencer as sq
from .backends import DmxLights, LightDeviceError, SerialLights, SimLights
from .spec import SPEC


def new_session_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(2)


class LightController(NodeLogic):
    def on_start(self):
        p = self.params
        self.gone: dict[str, str] = {}  # nodes that ended for good -> how (PeerGone)
        try:
            self.rig = load_rig(p["rig"]) if p["rig"] else None
            self.layout = self.rig.layout() if self.rig else layout_from_spec(p["layout"])
            self.programs: dict[str, object] = {}
            self.program = self._program(p["pattern_set"])
            self.patterns = self.program.patterns
        except (LayoutError, RigError, ValueError) as exc:
            self.ctx.log.error("lights.config", f"cannot use the configured layout/patterns: {exc}")
            self.ctx.stop("bad configuration")
            return
        bad = [s for s in p["polarizations"] if s not in ("cross", "parallel")]
        if bad or not p["polarizations"]:
            self.ctx.log.error("lights.config", f"polarizations must be cross and/or parallel, got {p['polarizations']}")
            self.ctx.stop("bad configuration")
            return
        self.calibration = dict(p["calibration"])
        if self.rig is not None:
            self.calibration.update(cameras=self.rig.leaks(), rig=self.rig.describe(),
                                    channel_balance=self.rig.channel_balance())
            self.ctx.log.info("lights.rig", f"rig {self.rig.name} ({p['rig']}, hash {self.rig.hash}): "
                              f"{int(self.rig.present.sum())} of {self.rig.n} lights present")
        self.setups: dict[str, dict] = {}  # session -> its pattern set, polarizations, scene
        self.backend = self._make_backend()
        self.device_ok = False
        self.opened = False  # the device opened once: only then can it be lit, and need turning off
        self.sequencer = sq.Sequencer(sq.Timing(p["settle_s"], p["frame_timeout_s"], p["ready_timeout_s"],
                                                p["reruns"]))
        self.driver = Driver(self.ctx, self.sequencer, self._execute)
        self.awaited: tuple | None = None  # (session, step, its latch on ctx.monotonic()): the notices it waits for
        self.notices_after: float | None = None  # the last step's last notice, this long after its latch
        self.wake_timer = None
        self.sessions_started = 0
        self._refused: str | None = None
        self.keepalive = self.ctx.call_every(p["keepalive_s"], self._keepalive)
        self._open_device()

    def _make_backend(self):
        p = self.params
        pol = {"mode": p["polarization_mode"], "port": p["rotator_port"], "angles": p["rotator_angles"]}
        args = (self.layout.n, p["bit_depth"], pol)
        if p["backend"] == "serial":
            return SerialLights(*args, port=p["serial_port"], baudrate=p["baudrate"], ack_timeout_s=p["ack_timeout_s"],
                                retries=p["retries"], watchdog_ms=p["watchdog_ms"])
        if p["backend"] == "dmx":
            return DmxLights(*args, ports=list(p["dmx_ports"]), dmx_bits=p["dmx_bits"])
        return SimLights(*args)

    def _open_device(self) -> bool:
        try:
            info = self.backend.open()
        except LightDeviceError as exc:
            self.device_ok = False
            self.ctx.log.error("lights.device", str(exc), backend=self.backend.name)
            return False
        self.device_ok = True
        self.opened = True
        self.ctx.log.info("lights.device", f"{self.backend.name} lights ready", **{k: str(v) for k, v in info.items()})
        try:
            self.backend.off()
        except LightDeviceError as exc:
            self.ctx.log.warning("lights.device", f"lights-off on open failed: {exc}")
        return True

    def _program(self, set_name: str):
        """The compiled program of a pattern set (compiled once)."""
        if set_name not in self.programs:
            self.programs[set_name] = compile_program(self.layout, pattern_set(set_name, self.layout.n),
                                                      self.params["bit_depth"])
        return self.programs[set_name]

    @property
    def session(self):
        """The running session's progress (None when idle)."""
        return self.sequencer.session

    def _session_calibration(self) -> dict:
        """What the rig file measured, and (a graph across hosts) the hosts' clocks at this session's start,
        as seen from this node's host, which stamps the latches."""
        clocks = self.ctx.host_clocks()
        return {**self.calibration, **({"clocks": clocks} if clocks else {})}

    # ------------------------------------------------------------ the machine's actions

    def _execute(self, action):
        p = self.params
        if isinstance(action, sq.PublishStart):
            setup = self.setups[action.session]
            program = self._program(setup["pattern_set"])
            self.ctx.publish("session", SessionStart(
                pattern_set=setup["pattern_set"], patterns=list(program.patterns),
                polarizations=list(setup["polarizations"]), cameras=list(action.cameras),
                layout=self.layout.to_dict(), layout_hash=self.layout.hash, bit_depth=p["bit_depth"],
                settle_s=p["settle_s"], calibration=self._session_calibration(), scene=dict(setup["scene"]),
                backend=self.backend.name, session=action.session, capture_ns=time.time_ns()))
        elif isinstance(action, sq.Show):
            levels = self._program(self.setups[action.session]["pattern_set"]).levels_of(action.pattern)
            try:
                return [sq.Shown(self.backend.show(levels, action.polarization))]
            except LightDeviceError as exc:
                self.device_ok = False
                return [sq.ShowFailed(str(exc))]
        elif isinstance(action, sq.PublishState):
            levels = self._program(self.setups[action.session]["pattern_set"]).levels_of(action.pattern)
            self.ctx.publish("state", LightState(step=action.step, steps_total=action.steps_total,
                                                 pattern=action.pattern, polarization=action.polarization,
                                                 bit_depth=p["bit_depth"], attempt=action.attempt, levels=levels,
                                                 session=action.session, capture_ns=action.latched_ns))
            self._await_notices(action.session, action.step)
        elif isinstance(action, sq.LightsOff):
            self._lights_off(action.why)
        elif isinstance(action, sq.PublishEnd):
            self._await_notices(None)
            self.ctx.publish("end", SessionEnd(status=action.status, reason=action.reason,
                                               steps_total=action.steps_total, steps_done=action.steps_done,
                                               frames_expected=action.frames_expected,
                                               frames_received=action.frames_received, retries=action.retries,
                                               session=action.session, capture_ns=time.time_ns()))
            if p["auto_start"] and self.sessions_started < p["auto_sessions"]:
                self.ctx.call_later(0.0, self._auto)
        elif isinstance(action, sq.Refuse):
            self._refused = action.text
        elif isinstance(action, sq.Rerun):
            self.ctx.log.warning("lights.rerun", f"capturing session {action.of} again as {action.session}",
                                 session=action.session)
            self.ctx.call_later(0.0, lambda: self._rerun(action))
        else:
            raise TypeError(f"unknown action {action!r}")
        return None

    def _await_notices(self, session: str | None, step: int = -1) -> None:
        """Stay awake (``spin_s``) around when this step's notices are due: as long after its latch as the last
        step's came (the first step of a session has no estimate). None: no step is waited for."""
        self.ctx.stay_awake(0.0)
        if self.wake_timer is not None:
            self.wake_timer.cancel()
            self.wake_timer = None
        if session is None or (self.awaited is not None and self.awaited[0] != session):
            self.notices_after = None  # another session may expose for another time
        now = self.ctx.monotonic()
        self.awaited = None if session is None else (session, step, now)
        spin, after = self.params["spin_s"], self.notices_after
        if session is not None and spin > 0 and after is not None:
            self.wake_timer = self.ctx.call_later(max(0.0, after - spin),
                                                  lambda: self.ctx.stay_awake(now + after + spin))

    def _feed(self, event) -> None:
        """Feed the machine; a refusal becomes the command's error."""
        self._refused = None
        self.driver.feed(event)
        if self._refused is not None:
            raise CommandError(self._refused)

    # ------------------------------------------------------------ sessions

    def on_graph_ready(self):
        if self.params["auto_start"]:
            self.ctx.call_later(0.0, self._auto)

    def _auto(self):
        if self.sessions_started < self.params["auto_sessions"] and self.session is None:
            self.start_session()

    def start_session(self, sid: str | None = None, *, pattern_set: str | None = None, polarizations=None,
                      scene: dict | None = None) -> str:
        """Start a session; a calibration recipe may ask for another pattern set, polarizations and (sim) scene."""
        if self.session is not None:
            raise CommandError(f"session {self.session.id} is still running")
        p = self.params
        setup = {"pattern_set": pattern_set or p["pattern_set"],
                 "polarizations": list(polarizations or p["polarizations"]),
                 "scene": dict(p["scene"] if scene is None else scene)}
        if setup["pattern_set"] not in ALL_SETS:
            raise CommandError(f"unknown pattern set {setup['pattern_set']!r} (known: {', '.join(ALL_SETS)})")
        bad = [s for s in setup["polarizations"] if s not in ("cross", "parallel")]
        if bad or len(set(setup["polarizations"])) != len(setup["polarizations"]):
            raise CommandError(f"polarizations must be cross and/or parallel, each once, got {setup['polarizations']}")
        try:
            program = self._program(setup["pattern_set"])
        except PatternError as exc:
            raise CommandError(str(exc)) from None
        if not self.device_ok and not self._open_device():
            raise CommandError(f"the {self.backend.name} lights are not available (see the node's log)")
        gone = [f"{c} ({self.gone[c]})" for c in p["cameras"] if c in self.gone]
        if gone:  # it would wait for their answers, then time out
            raise CommandError(f"camera {', '.join(gone)} ended and is not restarted: no session can have its "
                               "frames (launch the graph again, or leave it out of lights.cameras)")
        sid = sid or new_session_id()
        self.setups[sid] = setup
        while len(self.setups) > 64:
            self.setups.pop(next(iter(self.setups)))
        steps = tuple((pol, pat) for pol in setup["polarizations"] for pat in program.patterns)
        try:
            self._feed(sq.Start(sid, steps, tuple(p["cameras"])))
        except CommandError:
            self.setups.pop(sid, None)
            raise
        self.sessions_started += 1
        return sid

    def _rerun(self, action) -> None:
        self.setups[action.session] = self.setups.get(action.of, {"pattern_set": self.params["pattern_set"],
                                                                   "polarizations": list(self.params["polarizations"]),
                                                                   "scene": dict(self.params["scene"])})
        try:
            self._feed(sq.Start(action.session, action.steps, action.cameras, rerun_of=action.of))
            self.sessions_started += 1
        except CommandError as exc:
            self.ctx.log.error("lights.rerun_failed", f"could not capture {action.of} again: {exc}")

    def on_peer_restarted(self, node, how, subscribes):
        self.gone.pop(node, None)  # (a node of a host that was lost, and joined again)
        if self.ctx.topic("session") in subscribes:  # it held state of the sessions it heard of
            self.driver.feed(sq.PeerRestarted(node, how))

    def on_peer_gone(self, node, how, subscribes):
        self.gone[node] = how
        if self.session is not None and self.ctx.topic("session") in subscribes:  # it took part in the session
            self.driver.feed(sq.Abort(f"node {node} ended mid-session ({how}) and is not restarted"))

    def on_message(self, port, msg, meta):
        if not isinstance(msg, FrameNotice):
            return
        source, pub_id = (meta.source, meta.pub_id) if meta is not None else (None, 0)
        if self.awaited is not None and (msg.session, msg.step) == self.awaited[:2] and msg.status == "ok":
            self.notices_after = self.ctx.monotonic() - self.awaited[2]  # the last camera's overwrites
        if msg.step == FrameNotice.READY:
            self.driver.feed(sq.Ready(msg.session, msg.camera, msg.status == "ok", msg.detail, source, pub_id,
                                      preparing=msg.status == "preparing"))
        else:
            self.driver.feed(sq.Delivered(msg.session, msg.camera, msg.step, msg.status == "ok", msg.detail,
                                          source, pub_id))

    def on_command(self, name, args):
        if name == "capture":
            scene = args.get("scene")
            if scene is not None and not isinstance(scene, dict):
                raise CommandError("scene must be a mapping")
            pols = args.get("polarizations")
            if pols is not None and (not isinstance(pols, list) or not all(isinstance(x, str) for x in pols)):
                raise CommandError("polarizations must be a list of cross/parallel")
            set_name = args.get("pattern_set")
            if set_name is not None and not isinstance(set_name, str):
                raise CommandError("pattern_set must be a name")
            sid = self.start_session(args.get("session") or None, pattern_set=set_name, polarizations=pols,
                                     scene=scene)
            setup = self.setups[sid]
            return {"session": sid, "steps": len(self.session.steps) if self.session else 0,
                    "pattern_set": setup["pattern_set"], "patterns": list(self._program(setup["pattern_set"]).patterns),
                    "polarizations": setup["polarizations"], "cameras": list(self.params["cameras"])}
        if name == "result":
            sid = args.get("session")
            res = self.sequencer.result(sid)
            if res is None:
                raise CommandError(f"no session {sid!r} here (recent: {', '.join(self.sequencer.results) or 'none'})")
            return res
        if name == "status":
            s = self.session
            return {"busy": s is not None, "session": s.id if s else None, "step": s.step if s else None,
                    "sessions_run": self.sequencer.sessions_run, "device_ok": self.device_ok,
                    "backend": self.backend.name, "counters": self.backend.counters(),
                    "pattern_set": self.params["pattern_set"]}
        if name == "lights_off":
            self._lights_off("requested")
            return {"off": True}
        if name == "abort":
            self._feed(sq.Abort("aborted on request"))
            return {"aborted": True}
        raise CommandError(f"unknown command {name!r} (capture, result, status, lights_off, abort)")

    # ------------------------------------------------------------ device

    def _lights_off(self, why: str) -> None:
        if not self.opened:
            # a device that never opened was never lit: nothing to turn off, and no error to report again
            self.ctx.log.info("lights.off", f"lights off ({why}): the {self.backend.name} device was never opened")
            return
        try:
            self.backend.off()
        except LightDeviceError as exc:
            self.device_ok = False
            self.ctx.log.error("lights.off_failed", f"could not turn the lights off ({why}): {exc}")

    def _keepalive(self):
        if self.device_ok and self.backend.lit:
            try:
                self.backend.keepalive()
            except LightDeviceError as exc:
                self.device_ok = False
                self.ctx.log.error("lights.device", f"keepalive failed: {exc}")
                self.driver.feed(sq.DeviceLost(str(exc)))

    def on_stop(self):
        if getattr(self, "sequencer", None) is not None and self.session is not None:
            self.driver.feed(sq.Abort("light controller stopping"))
        if hasattr(self, "backend"):
            self._lights_off("shutdown")
            self.backend.close()

    def stats_extra(self):
        if not hasattr(self, "backend"):
            return {}
        return {"sessions_run": self.sequencer.sessions_run, "busy": self.session is not None,
                "refused_notices": self.sequencer.refused_notices,
                "device_ok": self.device_ok, **self.backend.counters()}


if __name__ == "__main__":
    main(SPEC, LightController)
