"""Typed messages the graph exchanges (schema name = class name, version 1).

Every message also carries ``session`` and ``capture_ns`` (header keys, see
:class:`messages.wire.Message`). Units: seconds for durations, nanoseconds
(``time.time_ns()`` epoch) for stamps, DN for raw pixel values.

A change to a class's fields is a new ``VERSION``; decoders name the versions
they understand, so an old node fails loudly on a new message instead of
misreading it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .wire import Message, array_dict_field, array_field, register

POLARIZATIONS = ("cross", "parallel")

#: What a camera knows of its pixel values (``Frame.linearity``): ``linear`` (raw or linear sensor data),
#: ``linearised`` (a measured response curve was applied), ``nonlinear`` (tone-mapped or gamma-encoded,
#: no curve: maps from it are flagged, never valid), ``unknown`` (8-bit data of a camera that does not say).
LINEARITY = ("linear", "linearised", "nonlinear", "unknown")


def worse_linearity(*values: str) -> str:
    """The least trustworthy of several frames' linearity (an unknown word counts as the worst)."""
    order = ("linear", "linearised", "unknown", "nonlinear")
    return max(values, key=lambda v: order.index(v) if v in order else len(order)) if values else "linear"


@register
@dataclass
class SessionStart(Message):
    """Published by the light controller before the first pattern of a session.

    ``layout`` is :meth:`messages.layouts.Layout.to_dict`; ``patterns`` is the
    order the patterns are shown in (per polarization state); ``scene`` is the
    simulator scene description (empty for a real subject). ``calibration``
    holds what the rig file measured (:func:`camera_calibration` reads it):
    ``specular_leak`` and ``diffuse_leak`` (every camera), ``cameras``
    (``{camera: {specular_leak, diffuse_leak}}``, which wins), ``rig``
    (``{name, file, hash, calibrated}``: the rig file the session ran on) and
    ``channel_balance`` (the full pattern's per-channel emission relative to
    its mono one, :meth:`messages.rig.Rig.channel_balance`).
    """

    SCHEMA = "SessionStart"
    VERSION = 1

    pattern_set: str
    patterns: list[str]
    polarizations: list[str]
    cameras: list[str]
    layout: dict[str, Any]
    layout_hash: str
    bit_depth: int
    settle_s: float
    calibration: dict[str, Any] = field(default_factory=dict)
    scene: dict[str, Any] = field(default_factory=dict)
    backend: str = "sim"


@register
@dataclass
class SessionEnd(Message):
    """Published by the light controller when a session completes or aborts.

    A session's steps are every pattern of ``SessionStart.patterns`` under
    ``polarizations[0]``, then under ``polarizations[1]`` (:func:`session_steps`);
    ``steps_done`` says that the first ``steps_done`` of them were delivered by
    every camera, so a node downstream knows which frames are still to come
    (:func:`delivered_frames`) and which never will.
    """

    SCHEMA = "SessionEnd"
    VERSION = 1

    status: str  # "complete" | "aborted"
    reason: str
    steps_total: int
    steps_done: int
    frames_expected: int
    frames_received: int
    retries: int


@register
@dataclass
class LightState(Message):
    """The LEDs show ``pattern`` in ``polarization``; ``capture_ns`` is when they latched.

    ``levels`` are the per-LED drive levels exactly as sent to the hardware
    (0 .. 2**bit_depth - 1), in layout order.
    """

    SCHEMA = "LightState"
    VERSION = 1

    step: int
    steps_total: int
    pattern: str
    polarization: str
    bit_depth: int
    attempt: int
    levels: np.ndarray = array_field(dtypes=["u1", "<u2"], ndim=[1])


@register
@dataclass
class Frame(Message):
    """One photograph, tagged with what the lights showed.

    ``intrinsics`` is K (3x3, row-major, pixels), ``pose`` the 4x4 row-major
    world-from-camera transform (OpenCV camera axes: x right, y down, z
    forward). ``noise`` holds the camera's noise model: ``e_per_dn``
    (conversion gain at this gain setting) and ``read_noise_dn`` (empty if
    unknown). ``radiance_scale`` is the photometric calibration: DN per second
    at gain 1 for unit radiance (0 if uncalibrated). ``linearity`` says what
    the pixel values are (:data:`LINEARITY`). A light state photographed at
    several exposures (an HDR set) gives ``brackets`` frames, ``bracket`` 0
    to ``brackets - 1``, which the separator merges. ``distortion`` is the
    lens model (k1, k2, p1, p2[, k3], :mod:`messages.geometry`; empty: an
    ideal pinhole): the pipeline undistorts pixel coordinates, never images.
    """

    SCHEMA = "Frame"
    VERSION = 2

    camera: str
    pattern: str
    polarization: str
    step: int
    exposure_s: float
    gain: float
    black_level: float
    white_level: float
    bit_depth: int
    intrinsics: list[float]
    pose: list[float]
    noise: dict[str, float]
    radiance_scale: float
    backend: str
    image: np.ndarray = array_field(dtypes=["u1", "<u2", "<f4"], ndim=[2, 3])
    linearity: str = "linear"
    bracket: int = 0
    brackets: int = 1
    distortion: list[float] = field(default_factory=list)


@register
@dataclass
class FrameV1(Message):
    """Frame version 1 (no linearity, no brackets): decoded from old recordings, upgraded to :class:`Frame`."""

    SCHEMA = "Frame"
    VERSION = 1

    camera: str
    pattern: str
    polarization: str
    step: int
    exposure_s: float
    gain: float
    black_level: float
    white_level: float
    bit_depth: int
    intrinsics: list[float]
    pose: list[float]
    noise: dict[str, float]
    radiance_scale: float
    backend: str
    image: np.ndarray = array_field(dtypes=["u1", "<u2", "<f4"], ndim=[2, 3])

    def upgrade(self) -> Frame:
        fields = {k: v for k, v in vars(self).items()}
        # version 1 cameras: the simulator and 16-bit sources were linear; 8-bit ones never said
        fields["linearity"] = "linear" if self.backend == "sim" or self.bit_depth > 8 else "unknown"
        return Frame(**fields)


@register
@dataclass
class FrameNotice(Message):
    """A camera's small receipt for the light controller: the frame for ``step`` is out.

    ``step`` :attr:`READY` (-1) answers a SessionStart: the camera has prepared
    for the session (``status`` "ok") or cannot take it (``status`` "error",
    ``detail`` says why). The light controller lights step 0 only when every
    camera of the session is ready. A camera whose preparation takes long sends
    ``status`` "preparing" now and then (``detail``: how far it got); the light
    controller waits for it as long as it keeps saying so.
    """

    SCHEMA = "FrameNotice"
    VERSION = 1
    READY = -1

    camera: str
    step: int
    pattern: str
    polarization: str
    status: str  # "ok" | "error" | "preparing" (step READY only)
    detail: str
    frame_seq: int


@register
@dataclass
class SeparatedFrame(Message):
    """Specular and diffuse of one pattern, in linear units.

    ``specular`` = parallel - cross (signed, never clamped), ``diffuse`` = 2 * cross,
    after black level, exposure and gain are removed. ``units`` is ``radiance``
    (divided by the camera's radiance_scale) or ``dn_per_s`` (uncalibrated).
    ``saturated`` is 1 where either input photograph was clipped. ``noise``
    carries the sensor model in these units: ``e_per_dn``, ``read_noise_dn``
    and ``dn_per_unit`` (DN of the raw photographs per unit here). For a
    merged HDR set, ``exposure_scale`` gives that DN per unit per pixel (the
    sum over the exposures that were not clipped there). ``linearity`` is the
    photographs' (:data:`LINEARITY`); ``distortion`` their camera's lens
    model (as in :class:`Frame`).
    """

    SCHEMA = "SeparatedFrame"
    VERSION = 2

    camera: str
    pattern: str
    exposure_s: float
    units: str
    intrinsics: list[float]
    pose: list[float]
    noise: dict[str, float]
    specular: np.ndarray = array_field(dtypes=["<f4"], ndim=[2, 3])
    diffuse: np.ndarray = array_field(dtypes=["<f4"], ndim=[2, 3])
    saturated: np.ndarray = array_field(dtypes=["u1"], ndim=[2])
    exposure_scale: np.ndarray | None = array_field(dtypes=["<f4"], ndim=[2], optional=True)
    linearity: str = "linear"
    distortion: list[float] = field(default_factory=list)


@register
@dataclass
class SeparatedFrameV1(Message):
    """SeparatedFrame version 1, upgraded to :class:`SeparatedFrame` when decoded."""

    SCHEMA = "SeparatedFrame"
    VERSION = 1

    camera: str
    pattern: str
    exposure_s: float
    units: str
    intrinsics: list[float]
    pose: list[float]
    noise: dict[str, float]
    specular: np.ndarray = array_field(dtypes=["<f4"], ndim=[2, 3])
    diffuse: np.ndarray = array_field(dtypes=["<f4"], ndim=[2, 3])
    saturated: np.ndarray = array_field(dtypes=["u1"], ndim=[2])

    def upgrade(self) -> SeparatedFrame:
        return SeparatedFrame(**vars(self), linearity="unknown")


#: the maps of a Maps message that are unit vectors (world frame, x, y, z), not colours or scalars
VECTOR_MAPS = ("specular_normal", "diffuse_normal", "tangent")


@register
@dataclass
class Maps(Message):
    """Per-pixel reflectance maps of one camera in one session.

    ``labels`` describes each map (units, convention, channels); ``complete``
    is False when patterns were missing and only some maps could be computed
    (``missing`` names the patterns, ``omitted`` the maps left out).
    """

    SCHEMA = "Maps"
    VERSION = 1

    camera: str
    complete: bool
    missing: list[str]
    omitted: list[str]
    labels: dict[str, Any]
    layout_hash: str
    lut_version: str
    output_dir: str
    maps: dict = array_dict_field(dtypes=["<f4", "u1"], ndim=[2, 3])


@register
@dataclass
class Log(Message):
    """A structured log record. ``event`` is a stable dotted code, e.g. ``separator.mismatch``."""

    SCHEMA = "Log"
    VERSION = 1

    level: str  # "debug" | "info" | "warning" | "error"
    event: str
    text: str
    fields: dict[str, Any] = field(default_factory=dict)


@register
@dataclass
class Stats(Message):
    """A node's periodic counters. ``topics`` maps topic -> counters (see nodes/runtime)."""

    SCHEMA = "Stats"
    VERSION = 1

    uptime_s: float
    period_s: float
    topics: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)


def camera_calibration(calibration: dict, camera: str) -> dict[str, float]:
    """``{specular_leak, diffuse_leak}`` of one camera from a SessionStart's ``calibration``."""
    out = {"specular_leak": 0.0, "diffuse_leak": 0.0}
    for source in (calibration, (calibration.get("cameras") or {}).get(camera) or {}):
        for k in out:
            if isinstance(source.get(k), (int, float)) and not isinstance(source.get(k), bool):
                out[k] = float(source[k])
    return out


def session_steps(start: SessionStart) -> list[tuple[str, str]]:
    """The (polarization, pattern) of every step of a session, in capture order."""
    return [(pol, pat) for pol in start.polarizations for pat in start.patterns]


def delivered_frames(start: SessionStart, end: SessionEnd) -> set[tuple[str, str, str]]:
    """(camera, pattern, polarization) of every frame a SessionEnd says was delivered."""
    done = session_steps(start)[:max(0, end.steps_done)]
    return {(cam, pat, pol) for cam in start.cameras for pol, pat in done}


MESSAGE_TYPES = {cls.SCHEMA: cls for cls in
                 (SessionStart, SessionEnd, LightState, Frame, FrameNotice, SeparatedFrame, Maps, Log, Stats)}
