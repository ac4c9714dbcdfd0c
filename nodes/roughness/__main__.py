"""Roughness node process (``python -m nodes.roughness``): the shell around :class:`~.collect.Collector`.

It carries out the machine's actions: the lookup table of a session, the
maps of one camera (``pipeline.process``: estimation and map files), the
Maps message.
"""

from __future__ import annotations

import time

import numpy as np

from lightstage.messages.rig import RigError, load_rig
from lightstage.messages.types import Maps, SeparatedFrame, SessionEnd, SessionStart
from lightstage.nodes.runtime import NodeLogic, main
from lightstage.nodes.runtime.machine import Driver, Tick
from . import collect as co
from .pipeline import SessionInfo, process, program_and_lut
from .spec import SPEC


class RoughnessNode(NodeLogic):
    def on_start(self):
        p = self.params
        self.collector = co.Collector(co.CollectConfig(p["start_wait_s"], p["end_grace_s"], p["exit_when_idle_s"],
                                                       int(p["hold_max_mb"] * (1 << 20))))
        self.rig = None
        if p["rig"]:
            try:
                self.rig = load_rig(p["rig"])
            except RigError as exc:
                self.ctx.log.error("roughness.config", f"cannot use the rig file: {exc}")
                self.ctx.stop("bad configuration")
                return
        self.driver = Driver(self.ctx, self.collector, self._execute)
        self.driver.feed(Tick())  # arms the idle exit of replays, should nothing ever come

    def on_message(self, port, msg, meta):
        if isinstance(msg, SessionStart):
            self.driver.feed(co.SessionStarted(msg))
        elif isinstance(msg, SeparatedFrame):
            self.driver.feed(co.PatternArrived(msg))
        elif isinstance(msg, SessionEnd):
            self.driver.feed(co.SessionEnded(msg))

    def _execute(self, action):
        if isinstance(action, co.PrepareTable):
            t0 = time.monotonic()
            try:  # build or load it before frames
                program_and_lut(action.layout, action.patterns, action.bit_depth,
                                self.rig.layout() if self.rig else None)
            except ValueError as exc:
                self.ctx.log.error("roughness.bad_session", f"session {action.session}: {exc}",
                                   session=action.session)
                return None
            self.ctx.log.info("roughness.session", f"session {action.session}: table ready in "
                              f"{time.monotonic() - t0:.2f} s", session=action.session)
        elif isinstance(action, co.Compute):
            return [co.Computed(action.session, action.camera, self._compute(action))]
        elif isinstance(action, co.Stop):
            self.ctx.stop(action.reason)
        else:
            raise TypeError(f"unknown action {action!r}")
        return None

    def _compute(self, job: co.Compute) -> dict:
        session, camera, start = job.session, job.camera, job.start
        any_f = next(iter(job.frames.values()))
        cal = start.calibration
        balance = self.rig.channel_balance() if self.rig else cal.get("channel_balance")
        info = SessionInfo(session=session, camera=camera, layout=job.layout, patterns=tuple(start.patterns),
                           bit_depth=start.bit_depth, K=np.asarray(any_f.intrinsics).reshape(3, 3),
                           pose=np.asarray(any_f.pose).reshape(4, 4), noise=dict(any_f.noise), units=any_f.units,
                           extra={"scene": start.scene, "calibration": cal, "backend": start.backend,
                                  "rig": self.rig.describe() if self.rig else cal.get("rig") or {}},
                           distortion=list(getattr(any_f, "distortion", []) or []),
                           decode_layout=self.rig.layout() if self.rig else None,
                           channel_balance=balance if isinstance(balance, list) else None)
        p = self.params
        try:
            result, sidecar = process(info, job.frames, out_root=p["output_dir"] if p["write_files"] else None,
                                      workers=p["workers"] or None, min_confidence=p["min_confidence"])
        except (ValueError, OSError) as exc:
            self.ctx.log.error("roughness.failed", f"session {session} camera {camera}: {exc}", session=session,
                               camera=camera)
            return {"error": str(exc)}
        level = "info" if result.complete else "warning"
        self.ctx.log.log(level, "roughness.maps_written" if p["write_files"] else "roughness.maps",
                         f"session {session} camera {camera}: {len(result.maps)} maps"
                         + ("" if result.complete else f" (partial: missing {', '.join(result.missing)})"),
                         session=session, camera=camera, folder=sidecar.get("folder", ""),
                         valid_fraction=sidecar.get("summary", {}).get("valid_fraction", -1.0))
        if p["publish_maps"]:
            self.ctx.publish("maps", Maps(camera=camera, complete=result.complete, missing=result.missing,
                                          omitted=result.omitted, labels=result.labels,
                                          layout_hash=info.layout.hash, lut_version=sidecar["lut_version"],
                                          output_dir=sidecar.get("folder", ""), maps=result.maps, session=session,
                                          capture_ns=time.time_ns()))
        return {"folder": sidecar.get("folder", ""), "complete": result.complete, "missing": result.missing}

    def on_command(self, name, args):
        if name == "result":
            return {"cameras": self.collector.results.get(args.get("session"), {})}
        return super().on_command(name, args)

    def stats_extra(self):
        if not hasattr(self, "collector"):
            return {}
        c = self.collector
        return {"computed": c.computed, "collecting": len(c.frames), "early": len(c.early),
                "unknown_session": c.unknown}


if __name__ == "__main__":
    main(SPEC, RoughnessNode)
