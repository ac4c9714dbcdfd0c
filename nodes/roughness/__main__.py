"""Roughness node process (``python -m nodes.roughness``): the shell around :class:`~.collect.Collector`.

It carries out the machine's actions: the lookup table of a session, the
maps of one camera (``pipeline.process``: estimation and map files, on the
node's worker thread, so commands such as ``result`` are answered while it
computes), the Maps message. While maps are being made it logs
``roughness.progress`` (stage, done, total) every ``PROGRESS_PERIOD_S``.
"""

from __future__ import annotations

import time

from lightstage.messages.rig import RigError, load_rig
from lightstage.messages.types import Maps, SeparatedFrame, SessionEnd, SessionStart
from lightstage.nodes.runtime import NodeLogic, main
from lightstage.nodes.runtime.machine import Driver, Tick
from . import collect as co, fused
from .mapfiles import compression_constant
from .pipeline import SessionInfo, process, program_and_lut, session_info
from .spec import SPEC

PROGRESS_PERIOD_S = 2.0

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
        try:
            compression_constant(p["exr_compression"])  # one this OpenEXR cannot write: said now, not per session
        except ValueError as exc:
            self.ctx.log.error("roughness.config", str(exc))
            self.ctx.stop("bad configuration")
            return
        self.progress: dict[tuple[str, str], dict] = {}  # (session, camera) -> stage, done, total, started
        self._progress_said: dict[tuple[str, str], tuple] = {}
        self.ctx.call_every(PROGRESS_PERIOD_S, self._log_progress)
        self.driver = Driver(self.ctx, self.collector, self._execute)
        self.driver.feed(Tick())  # arms the idle exit of replays, should nothing ever come
        self._load_kernel()

    def _load_kernel(self) -> None:
        """The estimator's compiled kernel, ready before the first session's maps (on the worker thread, so the
        session's table and maps queue behind it): where this installation never compiled it, that takes ~30 s."""
        t0 = time.monotonic()

        def done(compiled, error) -> None:
            if error is not None:
                self.ctx.log.error("roughness.kernel", f"the estimator's kernel could not be loaded: {error}")
            elif compiled:
                self.ctx.log.info("roughness.kernel", f"compiled the estimator's kernel in "
                                  f"{time.monotonic() - t0:.1f} s (once per installation: numba caches it)")

        self.ctx.run_in_background(fused.load, done)

    def on_message(self, port, msg, meta):
        if isinstance(msg, SessionStart):
            self.driver.feed(co.SessionStarted(msg))
        elif isinstance(msg, SeparatedFrame):
            self.driver.feed(co.PatternArrived(msg))
        elif isinstance(msg, SessionEnd):
            self.driver.feed(co.SessionEnded(msg))

    def _execute(self, action):
        if isinstance(action, co.PrepareTable):
            self._prepare_table(action)
        elif isinstance(action, co.Compute):
            self._start_compute(action)
        elif isinstance(action, co.Stop):
            self.ctx.stop(action.reason)
        else:
            raise TypeError(f"unknown action {action!r}")
        return None

    def _prepare_table(self, action: co.PrepareTable) -> None:
        """Build or load the session's table before its frames, on the worker thread (the first build for a
        new layout takes seconds); the maps of the session queue behind it."""
        started = []  # when the job began: it may have queued behind the kernel's compile
        decode_on = self.rig.layout() if self.rig else None
        self.ctx.log.info("roughness.table", f"session {action.session}: preparing the lookup table for layout "
                          f"{action.layout.name} ({action.layout.n} lights; the first build of a layout takes "
                          f"seconds, then it is cached)", session=action.session)

        def done(_, error) -> None:
            if isinstance(error, ValueError):
                self.ctx.log.error("roughness.bad_session", f"session {action.session}: {error}",
                                   session=action.session)
            elif error is not None:
                raise error
            else:
                self.ctx.log.info("roughness.session", f"session {action.session}: table ready in "
                                  f"{time.monotonic() - started[0]:.2f} s", session=action.session)

        def job():
            started.append(time.monotonic())
            return program_and_lut(action.layout, action.patterns, action.bit_depth, decode_on)

        self.ctx.run_in_background(job, done)

    def _start_compute(self, job: co.Compute) -> None:
        """The maps of one camera on the worker thread; their outcome comes back as a ``Computed`` event."""
        info = self._session_info(job)
        key = (job.session, job.camera)
        started = time.monotonic()
        self.progress[key] = {"stage": "queued", "done": 0, "total": 1, "started": started}

        def report(stage: str, done: int, total: int) -> None:  # worker thread: one dict assignment
            self.progress[key] = {"stage": stage, "done": done, "total": total, "started": started}

        p = self.params

        def work():
            return process(info, job.frames, out_root=p["output_dir"] if p["write_files"] else None,
                           workers=p["workers"] or None, min_confidence=p["min_confidence"], progress=report,
                           write_textures=p["write_textures"], exr_compression=p["exr_compression"])

        def done(outcome, error) -> None:
            self.progress.pop(key, None)
            self._progress_said.pop(key, None)
            self.driver.feed(co.Computed(job.session, job.camera, self._finish(info, outcome, error,
                                                                              time.monotonic() - started)))

        self.ctx.run_in_background(work, done)

    def _session_info(self, job: co.Compute) -> SessionInfo:
        return session_info(job.start, job.layout, job.camera, job.frames, self.rig)

    def _finish(self, info: SessionInfo, outcome, error: BaseException | None, took_s: float) -> dict:
        session, camera = info.session, info.camera
        if error is not None:
            known = isinstance(error, (ValueError, OSError))
            text = str(error) if known else f"{type(error).__name__}: {error}"
            self.ctx.log.error("roughness.failed", f"session {session} camera {camera}: {text}", session=session,
                               camera=camera)
            return {"error": text}
        result, sidecar = outcome
        p = self.params
        level = "info" if result.complete else "warning"
        self.ctx.log.log(level, "roughness.maps_written" if p["write_files"] else "roughness.maps",
                         f"session {session} camera {camera}: {len(result.maps)} maps in {took_s:.1f} s"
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

    def _log_progress(self) -> None:
        for (session, camera), pr in list(self.progress.items()):
            said = (pr["stage"], pr["done"])
            if self._progress_said.get((session, camera)) == said:
                continue
            self._progress_said[(session, camera)] = said
            self.ctx.log.info("roughness.progress", f"session {session} camera {camera}: {pr['stage']} "
                              f"{pr['done']}/{pr['total']} ({time.monotonic() - pr['started']:.0f} s)",
                              session=session, camera=camera, stage=pr["stage"], done=pr["done"],
                              total=pr["total"])

    def on_command(self, name, args):
        if name == "result":
            session = args.get("session")
            computing = {cam: {k: v for k, v in pr.items() if k != "started"}
                         | {"elapsed_s": round(time.monotonic() - pr["started"], 1)}
                         for (s, cam), pr in list(self.progress.items()) if s == session}
            return {"cameras": self.collector.results.get(session, {}), "computing": computing}
        return super().on_command(name, args)

    def stats_extra(self):
        if not hasattr(self, "collector"):
            return {}
        c = self.collector
        return {"computed": c.computed, "collecting": len(c.frames), "early": len(c.early),
                "unknown_session": c.unknown}

if __name__ == "__main__":
    main(SPEC, RoughnessNode)
