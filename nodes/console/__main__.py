"""Console node process (``python -m lightstage.nodes.console``): keeps references to the newest messages
(main thread) and serves them (``web.py``'s thread), turning them into previews only when a page asks."""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from lightstage.messages.types import Frame, LightState, Log, Maps, SessionEnd, SessionStart, Stats
from lightstage.nodes.runtime import NodeLogic, main
from . import view
from .launcher import Launcher, LauncherError
from .spec import SPEC
from .web import WebServer

MAP_PREVIEWS = ("specular_normal", "diffuse_albedo", "beckmann_m", "confidence")
NODES_EVERY_S = 1.0


class ConsoleNode(NodeLogic):
    def on_start(self):
        self.lock = threading.Lock()
        self.frames: dict[str, Frame] = {}  # camera -> newest frame (a reference, not a copy)
        self.previews: dict[str, tuple[int, dict]] = {}  # camera -> (id of the frame it shows, preview)
        self.state: dict = {}
        self.session: dict = {}
        self.sphere: list = []
        self.maps: dict[str, Maps] = {}
        self.map_previews: dict[str, tuple[int, dict]] = {}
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
            frames, maps = dict(self.frames), dict(self.maps)
            out = {"nodes": self.nodes, "rates": dict(self.rates), "session": dict(self.session),
                   "state": dict(self.state), "sphere": self.sphere, "log": list(self.logs)[-40:],
                   "error": self.error, "commands": bool(self.params["query"])}
        width = self.params["preview_px"]
        cameras = {}
        for cam, f in sorted(frames.items()):
            cached = self.previews.get(cam)
            if cached is None or cached[0] != id(f):
                p = view.frame_preview(f.image, f.black_level, f.white_level, width)
                p.update(pattern=f.pattern, polarization=f.polarization, step=f.step, session=f.session)
                cached = self.previews[cam] = (id(f), p)
            cameras[cam] = cached[1]
        out["cameras"] = cameras
        shown = {}
        for cam, m in sorted(maps.items()):
            cached = self.map_previews.get(cam)
            if cached is None or cached[0] != id(m):
                cached = self.map_previews[cam] = (id(m), {
                    "session": m.session, "complete": m.complete,
                    "maps": {name: view.map_preview(name, m.maps[name], width) for name in MAP_PREVIEWS
                             if name in m.maps}})
            shown[cam] = cached[1]
        out["maps"] = shown
        return out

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
