"""A recorded session as linear images: what every calibration solver starts from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightstage.messages.colour import any_channel, channel_mean
from lightstage.messages.types import Frame, SessionStart


class CalibrationError(ValueError):
    """Photographs that cannot be calibrated from (the message says what is missing or wrong)."""


@dataclass
class CameraShots:
    """One camera's photographs of a session: linear images (DN/s, or radiance) per (pattern, polarization)."""

    camera: str
    images: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    saturated: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    linearity: str = "linear"
    size: tuple[int, int] = (0, 0)  # (width, height)

    def image(self, pattern: str, polarization: str) -> np.ndarray:
        try:
            return self.images[(pattern, polarization)]
        except KeyError:
            raise CalibrationError(f"camera {self.camera}: no {polarization} photograph of pattern {pattern!r} "
                                   f"(have {len(self.images)})") from None


@dataclass
class SessionShots:
    start: SessionStart
    cameras: dict[str, CameraShots]


def linear_image(frames: list[Frame]) -> tuple[np.ndarray, np.ndarray]:
    """(linear float32 image, saturated mask) of one light state: a frame, or the merge of its exposures."""
    from lightstage.nodes.separator.hdr import merge_brackets
    from lightstage.nodes.separator.separate import linear

    if len(frames) > 1:
        m = merge_brackets(frames)
        return m.image, m.saturated
    f = frames[0]
    img, _ = linear(f)
    sat = f.image >= f.white_level
    return img, (any_channel(sat) if sat.ndim == 3 else sat)


def from_frames(start: SessionStart, frames) -> SessionShots:
    """Group Frame messages of one session (any order; a retried step's later frames win)."""
    sets: dict[tuple[str, str, str], dict[int, Frame]] = {}
    for f in frames:
        if f.session != start.session:
            continue
        key = (f.camera, f.pattern, f.polarization)
        held = sets.setdefault(key, {})
        if f.bracket in held or f.bracket == 0:
            held.clear()
        held[f.bracket] = f
    cams: dict[str, CameraShots] = {}
    for (cam, pattern, pol), held in sets.items():
        shots = cams.setdefault(cam, CameraShots(cam))
        group = [held[b] for b in sorted(held)]
        if len(group) != group[0].brackets:
            continue  # an incomplete exposure set: the step was not delivered
        img, sat = linear_image(group)
        shots.images[(pattern, pol)] = img
        shots.saturated[(pattern, pol)] = sat
        shots.size = (img.shape[1], img.shape[0])
        if group[0].linearity in ("nonlinear", "unknown"):
            shots.linearity = group[0].linearity
    return SessionShots(start, cams)


def read_sessions(recording: str | Path, keep=None) -> dict[str, SessionShots]:
    """Every session of a recording (or those whose SessionStart ``keep`` accepts), in one pass, in order."""
    from lightstage.messages.recording import RecordingError, open_recording
    from lightstage.messages.wire import DecodeError, decode, decode_header

    rec = open_recording(recording)
    starts: dict[str, SessionStart] = {}
    frames: dict[str, list] = {}
    for m in rec.messages():
        if m.schema not in ("SessionStart", "Frame"):
            continue
        try:
            if m.schema == "Frame" and decode_header(m.payload()[0])["session"] not in starts:
                continue  # a session not kept (or not started): not decoded
            msg, _ = decode([m.topic.encode(), *m.payload()])
        except (RecordingError, DecodeError) as exc:
            raise CalibrationError(f"{recording}: recorded message {m.sequence} does not decode: {exc}") from None
        if isinstance(msg, SessionStart):
            if keep is None or keep(msg):
                starts[msg.session] = msg
                frames.setdefault(msg.session, [])
        else:
            frames[msg.session].append(msg)
    out = {}
    for sid, start in starts.items():
        shots = from_frames(start, frames[sid])
        bad = [c for c, s in shots.cameras.items() if s.linearity == "nonlinear"]
        if bad:
            raise CalibrationError(f"session {sid}: camera(s) {', '.join(bad)} deliver nonlinear (tone-mapped) "
                                   f"photographs: calibrate their response first (lightstage calibrate response)")
        out[sid] = shots
    return out


def read_session(recording: str | Path, session: str | None = None) -> SessionShots:
    """A session of a recording (default: its last)."""
    sessions = read_sessions(recording, None if session is None else (lambda s: s.session == session))
    if not sessions:
        raise CalibrationError(f"{recording}: " + ("no session recorded" if session is None else
                                                   f"no session {session!r}"))
    shots = sessions[session] if session is not None else list(sessions.values())[-1]
    if not shots.cameras:
        raise CalibrationError(f"{recording}: session {shots.start.session} has no photographs")
    return shots


def to_u8(img: np.ndarray, mask: np.ndarray | None = None, percentile: float = 99.5) -> np.ndarray:
    """A linear image scaled to 8 bits for a detector (its bright percentile at 240)."""
    grey = channel_mean(img) if img.ndim == 3 else img
    vals = grey[mask] if mask is not None else grey
    top = float(np.percentile(vals[np.isfinite(vals)], percentile)) if vals.size else 1.0
    return np.clip(grey * (240.0 / max(top, 1e-12)), 0, 255).astype(np.uint8)
