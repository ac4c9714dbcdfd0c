"""Console node process (``python -m lightstage.nodes.console``): keeps references to the newest messages
(main thread) and serves them (``web.py``'s thread), turning them into previews only when a page asks."""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from lightstage.messages.layouts import Layout
from lightstage.messages.patterns import PatternError, compile_program
from lightstage.messages.types import Frame, LightState, Log, Maps, SeparatedFrame, SessionEnd, SessionStart, Stats
from lightstage.nodes.runtime import NodeLogic, main
from . import validation, view
from .launcher import Launcher, LauncherError
from .spec import SPEC
from .web import WebServer

MAP_PREVIEWS = ("specular_normal", "diffuse_albedo", "beckmann_m", "confidence")
NODES_EVERY_S = 1.0
SESSIONS_KEPT = 4  # sessions whose lights the validation rendering may still need (maps come after the end)


class ConsoleNode(NodeLogic):
    def on_start(self):
        self.lock = threading.Lock()
        self.frames: dict[str, Frame] = {}  # camera -> newest frame (a reference, not a copy)
        # camera -> (the frame it shows, its preview): the frame itself, not its id(), which a newer frame may
        # reuse once the old one is freed (the page then kept the old preview)
        self.previews: dict[str, tuple[Frame, dict]] = {}
        self.state: dict = {}
        self.session: dict = {}
        self.sphere: list = []
        self.maps: dict[str, Maps] = {}
        self.map_previews: dict[str, tuple[tuple, dict]] = {}  # camera -> ((maps, photograph), preview)
        # camera -> (its newest photograph of the validation pattern, its newest of any pattern): latest-mode delivery
        # keeps the newest of what queued, but a console slower than the session loses some (full queues drop)
        self.photos: dict[str, tuple[SeparatedFrame | None, SeparatedFrame | None]] = {}
        self.lights: dict[str, tuple] = {}  # session -> (LED directions, its compiled program, the validation pattern)
        self.logs: deque = deque(maxlen=80)
        self.stats: dict[str, tuple[float, dict]] = {}
        self.rates: dict[str, dict] = {}
        self.nodes: list = []
        self.nodes_at = 0.0
        self.error = ""
        self.launcher = Launcher(self.params["query"], self.ctx.name)
        self.server = WebServer(self.params["host"], self.params["port"], self.snapshot, self.command,
                                self.params["update_hz"], self.ctx.log)
        try:
            port = self.server.start()
        except OSError as exc:
            self.server = None
            self.ctx.log.error("console.listen_failed", f"cannot serve on {self.params['host']}:"
                               f"{self.params['port']}: {exc}")
            self.ctx.set_health(False, f"cannot serve on {self.params['host']}:{self.params['port']}: {exc}")
            return
        self.ctx.log.info("console.serving", f"console on http://{self.params['host']}:{port}/",
                          host=self.params["host"], port=port)

    # ------------------------------------------------ main thread: keep the newest messages

    def on_message(self, port, msg, meta):
        with self.lock:
            if isinstance(msg, Frame):
                self.frames[msg.camera] = msg
            elif isinstance(msg, LightState):
                full = float((1 << msg.bit_depth) - 1)
                self.state = {"session": msg.session, "step": msg.step, "steps": msg.steps_total,
                              "pattern": msg.pattern, "polarization": msg.polarization, "attempt": msg.attempt,
                              "levels": np.round(np.asarray(msg.levels, float) / full, 3).tolist()}
            elif isinstance(msg, SessionStart):
                self.session = {"id": msg.session, "pattern_set": msg.pattern_set, "cameras": list(msg.cameras),
                                "status": "running", "reason": ""}
                self.sphere = view.sphere_points(np.asarray(msg.layout["directions"], float).reshape(-1, 3))
                self._note_lights(msg)
            elif isinstance(msg, SeparatedFrame):
                lights = self.lights.get(msg.session)
                if lights is not None:
                    preferred, _ = self.photos.get(msg.camera, (None, None))
                    self.photos[msg.camera] = (msg if msg.pattern == lights[2] else preferred, msg)
            elif isinstance(msg, SessionEnd):
                if self.session.get("id") == msg.session:
                    self.session.update(status=msg.status, reason=msg.reason)
            elif isinstance(msg, Maps):
                self.maps[msg.camera] = msg
            elif isinstance(msg, Log):
                self.logs.append({"t": time.strftime("%H:%M:%S", time.localtime(msg.capture_ns / 1e9)),
                                  "node": meta.source, "level": msg.level, "event": msg.event, "text": msg.text})
            elif isinstance(msg, Stats):
                prev = self.stats.get(meta.source)
                self.stats[meta.source] = (msg.period_s, dict(msg.topics))
                self.rates[meta.source] = view.rates(prev[1] if prev else None, msg.topics, msg.period_s)

    def _note_lights(self, start: SessionStart) -> None:
        """The session's validation pattern and what it emits (the layout's nominal emission)."""
        pattern = self.params["validation_pattern"]
        if pattern == "last" and start.patterns:
            pattern = start.patterns[-1]
        if pattern == "off" or pattern not in start.patterns:
            return
        try:
            layout = Layout.from_dict(start.layout)
            program = compile_program(layout, start.patterns, start.bit_depth)
        except (PatternError, ValueError, KeyError) as exc:
            self.ctx.log.warning("console.validation", f"session {start.session}: no validation rendering: {exc}",
                                 session=start.session)
            return
        self.lights[start.session] = (layout.directions, program, pattern)
        while len(self.lights) > SESSIONS_KEPT:
            self.lights.pop(next(iter(self.lights)))

    def on_stop(self):
        if getattr(self, "server", None) is not None:
            self.server.stop()

    def stats_extra(self):
        server = getattr(self, "server", None)
        return {"pages": server.clients if server is not None else 0}

    # ------------------------------------------------ web thread: what a page shows, what it asks

    def snapshot(self) -> dict:
        now = time.monotonic()
        if now - self.nodes_at >= NODES_EVERY_S:
            self.nodes_at = now
            try:
                self.nodes = [{k: n[k] for k in ("name", "type", "state", "ready", "healthy", "health", "restarts")}
                              for n in self.launcher.request("nodes", timeout_s=1.0)]
            except LauncherError as exc:
                self.error = str(exc)
        with self.lock:
            frames, maps, photos, lights = dict(self.frames), dict(self.maps), dict(self.photos), dict(self.lights)
            out = {"nodes": self.nodes, "rates": dict(self.rates), "session": dict(self.session),
                   "state": dict(self.state), "sphere": self.sphere, "log": list(self.logs)[-40:],
                   "error": self.error, "commands": bool(self.params["query"])}
        width = self.params["preview_px"]
        cameras = {}
        for cam, f in sorted(frames.items()):
            cached = self.previews.get(cam)
            if cached is None or cached[0] is not f:
                p = view.frame_preview(f.image, f.black_level, f.white_level, width)
                p.update(pattern=f.pattern, polarization=f.polarization, step=f.step, session=f.session)
                cached = self.previews[cam] = (f, p)
            cameras[cam] = cached[1]
        out["cameras"] = cameras
        shown = {}
        for cam, m in sorted(maps.items()):
            photo = next((f for f in photos.get(cam, ()) if f is not None and f.session == m.session), None)
            key = (m, photo)
            cached = self.map_previews.get(cam)
            if cached is None or cached[0][0] is not m or cached[0][1] is not photo:
                cached = self.map_previews[cam] = (key, {
                    "session": m.session, "complete": m.complete,
                    "maps": {name: view.map_preview(name, m.maps[name], width) for name in MAP_PREVIEWS
                             if name in m.maps},
                    "validation": self._validation(m, photo, lights.get(m.session), width)})
            shown[cam] = cached[1]
        out["maps"] = shown
        return out

    def _validation(self, maps: Maps, photo: SeparatedFrame | None, lights, width: int) -> dict:
        """The maps rendered under the validation pattern beside its photograph (under the newest pattern of the
        session whose photograph came, if that one's did not), or why not."""
        pattern = self.params["validation_pattern"]
        if pattern == "off":
            return {"status": "off"}
        if lights is None:
            return {"status": f"no validation pattern ({pattern!r}) in this session, or its start was not seen"}
        directions, program, pattern = lights
        if photo is None:
            return {"status": "no photograph of this session reached the console (latest-mode delivery: a console "
                              "slower than the session loses some)"}
        try:
            emission = program.emission[program.index(photo.pattern)]
            numbers, images = validation.validate(maps.maps, photo.diffuse, photo.specular, photo.intrinsics,
                                                  photo.pose, photo.distortion, directions, emission, width)
        except (KeyError, ValueError) as exc:
            self.ctx.log.warning("console.validation", f"session {maps.session} camera {maps.camera}: no "
                                 f"validation rendering: {exc}", session=maps.session, camera=maps.camera)
            return {"status": f"cannot render these maps: {exc}"}
        if not numbers["pixels"]:
            return {"status": "no pixel of these maps can be rendered (none valid)"}
        note = "" if photo.pattern == pattern else f"the photograph of {pattern} did not reach the console"
        return {"status": "ok", "pattern": photo.pattern, "note": note, "units": photo.units, **numbers,
                "images": {k: view.png_b64(v) for k, v in images.items()}}

    def command(self, cmd: dict) -> dict:
        op = cmd.get("op")
        try:
            lights = [n["name"] for n in self.launcher.request("nodes") if n["type"] == "light_controller"]
            if len(lights) != 1:
                return {"ok": False, "error": f"the graph has {len(lights)} light controllers"}
            if op == "capture":
                args = {k: cmd[k] for k in ("pattern_set", "session") if cmd.get(k)}
                return {"ok": True, "result": self.launcher.command(lights[0], "capture", args)}
            if op == "abort":
                return {"ok": True, "result": self.launcher.command(lights[0], "abort")}
            return {"ok": False, "error": f"unknown command {op!r} (capture, abort)"}
        except LauncherError as exc:
            return {"ok": False, "error": str(exc)}


if __name__ == "__main__":
    main(SPEC, ConsoleNode)
