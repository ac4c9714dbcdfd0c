"""Batch reprocessing: every camera of every session in recordings (and capture folders), as jobs.

A job is one (recording, session, camera) or one capture folder. :func:`run_job` takes the recorded
SessionStart, Frames and SessionEnd of its session through the separator's and the roughness node's own
pure code (``nodes.separator.pairing.Pairing``, then ``nodes.roughness.pipeline``), so its maps are the
graph's, bit for bit; a folder goes through ``lightstage process``'s path. Before it computes, a job
hashes what it reads (the session's recorded message bytes, or the folder's files) with the software and
table versions; a folder already holding maps of that hash (``batch.json``) is skipped, so re-running a
batch does only what changed. Jobs are independent: ``lightstage batch`` runs them on a Dask cluster
(``tools/verbs/batch.py``), :func:`run_job` is the whole of what a worker does.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

MARKER = "batch.json"


@dataclass(frozen=True)
class Job:
    source: str  # a recording (first file of a split set) or a capture folder
    session: str = ""  # "" for a folder: its manifest says
    camera: str = ""

    @property
    def label(self) -> str:
        return f"{self.source} {self.session}/{self.camera}" if self.session else self.source


def _software() -> str:
    from lightstage.nodes.roughness.lut import LUT_VERSION
    try:
        from importlib.metadata import version
        return f"{version('lightstage')}/{LUT_VERSION}"
    except Exception:  # noqa: BLE001 - a source tree never installed
        return f"source/{LUT_VERSION}"


def discover(paths) -> tuple[list[Job], list[dict]]:
    """The jobs of ``paths`` (recordings, capture folders, or folders holding them), and the programs their
    sessions need (SessionStarts, to build each lookup table once before the jobs run)."""
    from lightstage.messages.recording import open_recording
    from lightstage.messages.wire import decode

    jobs, starts = [], []
    for p in map(Path, paths):
        if p.is_dir() and (p / "manifest.yaml").exists():
            jobs.append(Job(str(p.resolve())))
            continue
        for f in sorted(p.rglob("*.mcap")) if p.is_dir() else [p]:
            for m in open_recording(f).messages():  # a session's start is in the file its session began in
                if m.schema != "SessionStart":
                    continue
                start, _ = decode([m.topic.encode(), *m.payload()])
                starts.append({"start": start})
                jobs += [Job(str(f.resolve()), start.session, cam) for cam in start.cameras]
    return jobs, starts


def prepare_tables(starts: list[dict]) -> int:
    """Build (or load) each distinct program's table once, into the shared disk cache; returns how many."""
    from lightstage.messages.layouts import Layout
    from lightstage.nodes.roughness.pipeline import program_and_lut
    from lightstage.nodes.roughness.collect import moments_of

    done = set()
    for s in starts:
        start = s["start"]
        key = (start.layout_hash, tuple(start.patterns), start.bit_depth)
        if key in done or not moments_of(start.patterns) or set(start.polarizations) != {"cross", "parallel"}:
            continue
        program_and_lut(Layout.from_dict(start.layout), start.patterns, start.bit_depth)
        done.add(key)
    return len(done)


def _recorded(job: Job):
    """(start, frames of the camera, end, content hash) of a recorded session."""
    from lightstage.messages.recording import open_recording
    from lightstage.messages.types import Frame, SessionEnd, SessionStart
    from lightstage.messages.wire import decode

    h = hashlib.sha256(f"{_software()}|{job.session}|{job.camera}".encode())
    start = end = None
    frames = []
    rec = open_recording(job.source)
    for m in rec.messages():
        if m.schema not in ("SessionStart", "SessionEnd", "Frame"):
            continue
        msg, _ = decode([m.topic.encode(), *m.payload()])
        if msg.session != job.session or (isinstance(msg, Frame) and msg.camera != job.camera):
            continue
        for part in m.payload():
            h.update(part)
        if isinstance(msg, SessionStart):
            start = msg
        elif isinstance(msg, SessionEnd):
            end = msg
        else:
            frames.append(msg)
    if start is None:
        raise ValueError(f"{job.source}: no SessionStart of session {job.session!r}")
    if rec.damage:
        raise ValueError(f"{job.source}: the recording is damaged ({rec.damage[0]})")
    return start, frames, end, h.hexdigest()


def _separated(start, frames, end) -> dict:
    """The session's separated patterns, by the separator's own state machine with its default settings."""
    from lightstage.nodes.separator import pairing as pa
    from lightstage.nodes.separator.spec import SPEC

    p = SPEC.resolve_params({})
    machine = pa.Pairing(pa.PairingConfig(p["exposure_rtol"], p["max_pending"], p["end_grace_s"],
                                          p["start_wait_s"], int(p["hold_max_mb"] * (1 << 20))))
    out = {}
    events = [pa.SessionStarted(start), *(pa.FrameArrived(f) for f in frames)]
    if end is not None:
        events.append(pa.SessionEnded(end))
    for ev in events:
        for action in machine.handle(ev, 0.0):
            if isinstance(action, pa.PublishSeparated):
                out[action.message.pattern] = action.message
    return out


def _folder_hash(folder: Path) -> str:
    h = hashlib.sha256(_software().encode())
    for f in sorted(folder.rglob("*")):
        if f.is_file() and "maps" not in f.relative_to(folder).parts:
            h.update(str(f.relative_to(folder)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _done(folder: Path, key: str) -> bool:
    try:
        return json.loads((folder / MARKER).read_text())["input_hash"] == key
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _mark(folder: Path, job: Job, key: str) -> None:
    tmp = folder / (MARKER + ".tmp")
    tmp.write_text(json.dumps({"job": asdict(job), "input_hash": key, "software": _software()}, indent=1))
    os.replace(tmp, folder / MARKER)


def run_job(job: Job, out_root: str) -> dict:
    """Make (or skip) one job's maps under ``out_root``: ``{"job", "status": done | skipped, "folder"}``."""
    from lightstage.messages.layouts import Layout
    from lightstage.messages.names import check_session_id, inside, path_component
    from lightstage.nodes.roughness.pipeline import process, session_info
    from lightstage.nodes.roughness.spec import SPEC as ROUGHNESS

    out = Path(out_root)
    if not job.session:  # a capture folder
        from lightstage.tools.capture_folder import load_folder, process_folder
        folder_in = Path(job.source)
        key = _folder_hash(folder_in)
        cap = load_folder(folder_in)
        folder = inside(out, check_session_id(cap.session), path_component(cap.camera, "camera name"))
        if _done(folder, key):
            return {"job": asdict(job), "status": "skipped", "folder": str(folder)}
        _, sidecar, _ = process_folder(folder_in, out)
    else:
        start, frames, end, key = _recorded(job)
        folder = inside(out, check_session_id(job.session), path_component(job.camera, "camera name"))
        if _done(folder, key):
            return {"job": asdict(job), "status": "skipped", "folder": str(folder)}
        separated = _separated(start, frames, end)
        if "full" not in separated:
            raise ValueError(f"session {job.session} camera {job.camera}: no 'full' pattern separated "
                             f"({len(frames)} frames recorded)")
        info = session_info(start, Layout.from_dict(start.layout), job.camera, separated)
        _, sidecar = process(info, separated, out_root=out,
                             min_confidence=ROUGHNESS.resolve_params({})["min_confidence"])
    _mark(Path(sidecar["folder"]), job, key)
    return {"job": asdict(job), "status": "done", "folder": sidecar["folder"]}
