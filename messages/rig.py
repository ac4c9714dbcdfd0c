"""The rig file (``rig.yaml``, format ``lightstage-rig/1``): what a light stage measurably is.

One file holds everything the calibrations measure and every node and tool
uses: the lights (position or direction of each LED, its gain per colour
channel, whether it works), each camera (intrinsics, distortion, pose, size,
response curve, polarizer leaks), the subject centre, and the date and
residuals of each calibration. ``lightstage calibrate ...`` writes it; launch
files and capture manifests refer to it (``rig: rig.yaml``)::

    format: lightstage-rig/1
    name: stage-a
    center: [0.0, 0.0, 0.0]       # subject centre, world frame, metres: where light directions start
    radius: 1.0                   # nominal LED sphere radius (metres)
    lights:                       # in driver channel order
      - {position: [x, y, z], gain: [1.02, 0.98, 1.01]}     # per colour channel (R, G, B), mean over LEDs 1
      - {direction: [dx, dy, dz], gain: 1.0}               # a direction from the centre (no parallax known)
      - {position: [x, y, z], present: false}               # dead or missing
    cameras:
      cam0:
        size: [1280, 960]
        intrinsics: [fx, fy, cx, cy]        # pixels; a pixel's centre is at +0.5 (messages/geometry.py)
        distortion: [k1, k2, p1, p2, k3]    # OpenCV's model on normalised coordinates
        pose: [16 values]                   # world-from-camera, row-major, OpenCV camera axes
        response_curve: cam0-response.json  # optional, relative to this file
        leaks: {specular: 0.004, diffuse: 0.01}
    calibrations:                 # what each calibration measured, when, how well (free-form residuals)
      cameras: {date: "2026-12-15T09:12:00Z", rms_px: 0.07, views: 14}

The world frame is the one of :mod:`messages.geometry` (x right, y up, z
towards the front camera); a camera calibration defines it from the board's
origin view (``tools/calibration/cameras.py``).

:meth:`Rig.layout` gives the :class:`~messages.layouts.Layout` the patterns
are compiled for (directions from ``center``, Voronoi solid angles, mono gain
= mean of the channel gains, dead LEDs absent): its hash covers exactly what
the patterns depend on. :attr:`Rig.hash` covers the whole file's content, and
every map's sidecar records it with the file's name.
"""

from __future__ import annotations

import datetime
import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .document import Doc, DocumentError, load
from .geometry import distortion_coefficients, intrinsics_matrix
from .layouts import Layout, LayoutError, _finish

FORMAT = "lightstage-rig/1"
CHANNELS = 3


class RigError(ValueError):
    """A rig file that cannot be used (the message names the file, line and field)."""


@dataclass(frozen=True)
class RigCamera:
    name: str
    size: tuple[int, int]  # (width, height)
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy
    pose: tuple[float, ...]  # 16, row-major world-from-camera
    distortion: tuple[float, ...] = ()
    response_curve: str = ""  # path as written in the file (relative to it)
    specular_leak: float = 0.0
    diffuse_leak: float = 0.0

    @property
    def K(self) -> np.ndarray:
        return intrinsics_matrix(*self.intrinsics)

    @property
    def pose_matrix(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64).reshape(4, 4)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"size": list(self.size), "intrinsics": [float(x) for x in self.intrinsics],
                             "distortion": [float(x) for x in self.distortion],
                             "pose": [float(x) for x in self.pose]}
        if self.response_curve:
            d["response_curve"] = self.response_curve
        d["leaks"] = {"specular": float(self.specular_leak), "diffuse": float(self.diffuse_leak)}
        return d


@dataclass(frozen=True)
class Rig:
    name: str
    center: tuple[float, float, float]
    radius: float
    positions: np.ndarray | None  # (n, 3) metres, or None when only directions are known
    directions: np.ndarray  # (n, 3) unit, from ``center``
    channel_gains: np.ndarray  # (n, 3)
    present: np.ndarray  # (n,) bool
    cameras: dict[str, RigCamera] = field(default_factory=dict)
    calibrations: dict[str, Any] = field(default_factory=dict)
    path: Path | None = field(default=None, compare=False)

    @property
    def n(self) -> int:
        return len(self.directions)

    @property
    def gains(self) -> np.ndarray:
        """Mono gain per LED: the mean of its channel gains (what the patterns compensate)."""
        return self.channel_gains.mean(axis=1)

    def layout(self) -> Layout:
        """The layout the patterns are compiled for (see the module docstring)."""
        gains = np.where(self.present, self.gains, 1.0)
        if self.positions is not None:
            return _finish(self.name, self.positions, is_position=True, radius=self.radius,
                           subject_offset=self.center, gains=gains, present=self.present)
        return _finish(self.name, self.directions, is_position=False, radius=self.radius,
                       subject_offset=self.center, gains=gains, present=self.present)

    def channel_balance(self, emission: np.ndarray | None = None) -> list[float]:
        """Per colour channel, the full pattern's emission relative to its mono emission.

        The patterns compensate each LED's mono gain; an LED's colour (its channel gains
        relative to their mean) is left, and tints what a diffuse surface receives by
        sum_k E_k g_kc / g_k / sum_k E_k (``emission`` E: the full pattern's, default
        the solid angles). Diffuse albedo per channel is divided by this.
        """
        lay = self.layout()
        E = lay.weights if emission is None else np.asarray(emission, dtype=np.float64)
        ratio = self.channel_gains / np.maximum(self.gains, 1e-12)[:, None]
        total = float(np.sum(E * self.present))
        return [float(np.sum(E * self.present * ratio[:, c]) / total) for c in range(CHANNELS)]

    @property
    def hash(self) -> str:
        """16 hex digits over the whole content (not the file's formatting or its calibration notes)."""
        h = hashlib.sha256(FORMAT.encode())
        body = self.to_dict()
        body.pop("calibrations", None)
        h.update(json.dumps(body, sort_keys=True).encode())
        return h.hexdigest()[:16]

    def camera(self, name: str) -> RigCamera:
        try:
            return self.cameras[name]
        except KeyError:
            raise RigError(f"rig {self.name!r} has no camera {name!r} (has: {', '.join(self.cameras) or 'none'})") \
                from None

    def leaks(self) -> dict[str, dict[str, float]]:
        """Per camera ``{specular_leak, diffuse_leak}`` (what SessionStart.calibration carries)."""
        return {c.name: {"specular_leak": c.specular_leak, "diffuse_leak": c.diffuse_leak}
                for c in self.cameras.values()}

    def response_path(self, camera: str) -> Path | None:
        cam = self.camera(camera)
        if not cam.response_curve:
            return None
        p = Path(cam.response_curve)
        return p if p.is_absolute() or self.path is None else self.path.parent / p

    # -------------------------------------------------------- building and writing

    def with_lights(self, *, positions=None, directions=None, channel_gains=None, present=None) -> "Rig":
        pos = self.positions if positions is None else np.asarray(positions, dtype=np.float64)
        c = np.asarray(self.center)
        if directions is None:
            dirs = self.directions if positions is None else _unit(pos - c)
        else:
            dirs = _unit(np.asarray(directions, dtype=np.float64))
        return _checked(replace(self, positions=pos, directions=dirs,
                                channel_gains=self.channel_gains if channel_gains is None else
                                np.asarray(channel_gains, dtype=np.float64).reshape(-1, CHANNELS),
                                present=self.present if present is None else np.asarray(present, dtype=bool)))

    def with_camera(self, cam: RigCamera) -> "Rig":
        return replace(self, cameras={**self.cameras, cam.name: cam})

    def with_calibration(self, kind: str, residuals: dict[str, Any]) -> "Rig":
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        return replace(self, calibrations={**self.calibrations, kind: {"date": stamp, **residuals}})

    def to_dict(self) -> dict[str, Any]:
        lights = []
        for k in range(self.n):
            # full precision: a rig read back compiles the very same patterns (layout hash)
            entry: dict[str, Any] = ({"position": [float(x) for x in self.positions[k]]}
                                     if self.positions is not None else
                                     {"direction": [float(x) for x in self.directions[k]]})
            g = self.channel_gains[k]
            entry["gain"] = float(g[0]) if np.all(g == g[0]) else [float(x) for x in g]
            if not self.present[k]:
                entry["present"] = False
            lights.append(entry)
        return {"format": FORMAT, "name": self.name, "center": [float(x) for x in self.center],
                "radius": float(self.radius), "lights": lights,
                "cameras": {n: c.to_dict() for n, c in self.cameras.items()},
                "calibrations": _plain(self.calibrations)}

    def to_yaml(self) -> str:
        import yaml

        d = self.to_dict()
        head = {k: d[k] for k in ("format", "name", "center", "radius")}
        text = yaml.safe_dump(head, sort_keys=False, default_flow_style=None)
        text += "lights:\n" + "".join(f"  - {_flow(entry)}\n" for entry in d["lights"])
        cams = {n: {k: v for k, v in c.items()} for n, c in d["cameras"].items()}
        text += yaml.safe_dump({"cameras": cams}, sort_keys=False, default_flow_style=None, width=200) if cams \
            else "cameras: {}\n"
        if d["calibrations"]:
            text += yaml.safe_dump({"calibrations": d["calibrations"]}, sort_keys=False, default_flow_style=None,
                                   width=200)
        return text

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.to_yaml())
        tmp.replace(path)
        return path

    def describe(self) -> dict[str, Any]:
        """Where the rig came from, for SessionStart.calibration and map sidecars."""
        return {"name": self.name, "file": self.path.name if self.path else "", "hash": self.hash,
                "calibrated": sorted(self.calibrations)}


def _flow(value) -> str:
    return json.dumps(value, separators=(", ", ": "))  # JSON flow style is YAML flow style


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise RigError(f"light {int(np.argmin(n))} has a zero direction (or sits on the centre)")
    return v / n


def _checked(rig: Rig) -> Rig:
    n = rig.n
    if rig.channel_gains.shape != (n, CHANNELS) or rig.present.shape != (n,):
        raise RigError(f"{n} lights need {n} gains and presence flags")
    if np.any(rig.channel_gains[rig.present] <= 0) or not np.all(np.isfinite(rig.channel_gains)):
        raise RigError(f"light {int(np.argmax(~(rig.channel_gains > 0).all(1) & rig.present))} has a gain <= 0 "
                       f"(mark it present: false if it is dead)")
    if not rig.present.any():
        raise RigError("no light of the rig is present")
    return rig


def from_layout(layout: Layout, *, name: str | None = None, cameras: dict[str, RigCamera] | None = None) -> Rig:
    """A rig file's content for a layout on paper (the start of a calibration: ``calibrate init``)."""
    center = tuple(float(x) for x in layout.subject_offset)
    positions = None if layout.positions is None else np.asarray(layout.positions, dtype=np.float64)
    rig = Rig(name or layout.name, center, float(layout.radius), positions, np.asarray(layout.directions),
              np.repeat(np.asarray(layout.gains, dtype=np.float64)[:, None], CHANNELS, axis=1),
              np.asarray(layout.present, dtype=bool), dict(cameras or {}))
    return _checked(rig)


def load_rig(path: str | Path) -> Rig:
    """Read and check a rig file; :class:`RigError` names the line and field of any problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RigError(f"{path}: cannot read the rig file: {exc.strerror or exc}") from None
    return parse_rig(text, str(path), path=path)


def parse_rig(text: str, where: str, *, path: Path | None = None) -> Rig:
    """A rig file's text; :class:`RigError` names the line and field of any problem."""
    try:
        return _parse(text, where, path)
    except DocumentError as exc:
        raise RigError(str(exc)) from None


def _parse(text: str, where: str, path: Path | None) -> Rig:
    doc = load(text, where).expect("format", "name", "center", "radius", "lights", "cameras", "calibrations")
    fmt = doc.take("format", str)
    if fmt != FORMAT:
        raise RigError(f"{where}:{doc.line('format')}: format {fmt!r} is not {FORMAT!r}")
    name = doc.take("name", str, default=Path(where).stem)
    center = tuple(doc.take("center", list, length=3, default=[0.0, 0.0, 0.0], minimum=-100, maximum=100))
    radius = doc.take("radius", float, above=0.0, default=1.0)
    pos, dirs, gains, present, kinds = [], [], [], [], set()
    for i, node in doc.items_list("lights"):
        ld = doc.doc_at("lights", i, node).expect("position", "direction", "gain", "present")
        if ("position" in ld) == ("direction" in ld):
            raise ld.error(None, "give a position or a direction (one of them)")
        kind = "position" if "position" in ld else "direction"
        kinds.add(kind)
        vec = ld.take(kind, list, length=3, minimum=-100, maximum=100)
        (pos if kind == "position" else dirs).append([float(x) for x in vec])
        g = ld.take("gain", (float, list), default=1.0)
        if isinstance(g, list):
            if len(g) != CHANNELS or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in g):
                raise ld.error(ld.raw("gain"), f"must be one number or {CHANNELS} (R, G, B)", "gain")
            g = [float(x) for x in g]
        else:
            g = [g] * CHANNELS
        alive = ld.take("present", bool, default=True)
        if alive and min(g) <= 0:
            raise ld.error(ld.raw("gain"), "must be > 0 (mark a dead light present: false)", "gain")
        gains.append(g)
        present.append(alive)
        ld.finish()
    if len(kinds) > 1:
        raise RigError(f"{where}:{doc.line('lights')}: lights: give every light a position, or every light a "
                       f"direction (not a mix)")
    if len(gains) < 4:
        raise RigError(f"{where}:{doc.line('lights')}: lights: need at least 4, got {len(gains)}")
    c = np.asarray(center, dtype=np.float64)
    positions = np.asarray(pos, dtype=np.float64) if pos else None
    directions = _unit(positions - c) if positions is not None else _unit(np.asarray(dirs, dtype=np.float64))
    cameras = {}
    cams = doc.sub("cameras", default_empty=True)
    for cname in cams.keys():
        cd = cams.sub(cname).expect("size", "intrinsics", "distortion", "pose", "response_curve", "leaks")
        size = tuple(int(x) for x in cd.take("size", list, length=2, minimum=1, maximum=1 << 16))
        intr = tuple(float(x) for x in cd.take("intrinsics", list, length=4, above=-1e7))
        if intr[0] <= 0 or intr[1] <= 0:
            raise cd.error(cd.raw("intrinsics"), "fx and fy must be > 0", "intrinsics")
        dist = cd.take("distortion", list, default=[], length=(0, 4, 5), minimum=-100, maximum=100)
        pose = cd.take("pose", list, length=16, minimum=-1e4, maximum=1e4)
        P = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        if not np.allclose(P[:3, :3] @ P[:3, :3].T, np.eye(3), atol=1e-5) or not np.allclose(P[3], [0, 0, 0, 1]):
            raise cd.error(cd.raw("pose"), "must be a rigid transform (orthonormal rotation, last row 0 0 0 1)",
                           "pose")
        response = cd.take("response_curve", str, default="")
        ld = cd.sub("leaks", default_empty=True).expect("specular", "diffuse")
        leaks = (ld.take("specular", float, default=0.0, minimum=0.0, maximum=0.5),
                 ld.take("diffuse", float, default=0.0, minimum=0.0, maximum=0.5))
        ld.finish()
        cd.finish()
        distortion_coefficients(dist)
        cameras[cname] = RigCamera(cname, size, intr, tuple(float(x) for x in pose), tuple(float(x) for x in dist),
                                   response, *leaks)
    cams.finish()
    cal = doc.sub("calibrations", default_empty=True)
    calibrations = {k: _plain_value(cal, k) for k in cal.keys()}
    cal.finish()
    doc.finish()
    try:
        rig = _checked(Rig(name, center, radius, positions, directions, np.asarray(gains, dtype=np.float64),
                           np.asarray(present, dtype=bool), cameras, calibrations, path))
        rig.layout()  # solid angles: refuses coincident lights
    except (RigError, LayoutError) as exc:
        raise RigError(f"{where}: {exc}") from None
    return rig


def _plain_value(doc: Doc, key: str):
    from .document import to_python
    return to_python(doc.raw(key))


def rig_or_layout(spec: str, base: Path | None = None) -> tuple[Layout, Rig | None]:
    """The layout of a ``rig.yaml`` (with the rig) or of a layout spec (even, a .csv/.json file)."""
    from .layouts import layout_from_spec

    p = Path(spec)
    if base is not None and not p.is_absolute():
        p = base / p
    if p.suffix.lower() in (".yaml", ".yml"):
        rig = load_rig(p)
        return rig.layout(), rig
    return layout_from_spec(str(p) if p.exists() else spec), None
