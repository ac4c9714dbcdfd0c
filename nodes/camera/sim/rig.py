"""The simulated rig as a camera sees it: one session's photographs, deterministic.

:class:`SimRig` is what the ``sim`` camera backend runs, and what tests run
in-process to get the very same frames: scene, program and per-pattern
renderings are made once per session; each photograph is then the
polarization mix of the cached rendering, exposed by the sensor model with
noise seeded from (session, camera, step, attempt).

A :class:`SimTruth` makes the simulated world differ from what the rig
believes (the layout in SessionStart, the camera's parameters): LEDs where
they really are, with their real gains and colours, dead ones dark, the real
lens and pose, leaky polarizers. The lights still send the levels compiled
for the believed layout; the truth decides what those levels emit. This is
what the calibration tests and demo measure against.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from lightstage.messages.layouts import Layout
from lightstage.messages.patterns import compile_program
from .render import Lights, combine_polarization, expose, render_emissions
from .scenes import SimCamera, make_scene


@dataclass(frozen=True)
class SensorParams:
    exposure_s: float = 0.05
    gain: float = 1.0
    radiance_scale: float = 2.0e6  # DN per second at gain 1 for unit radiance
    black_level: float = 64.0
    bit_depth: int = 16
    e_per_dn: float = 4.0
    read_noise_dn: float = 2.0
    noise: bool = True
    specular_leak: float = 0.0
    diffuse_leak: float = 0.0
    led_radius_deg: float = 0.0

    @property
    def white_level(self) -> float:
        return float((1 << self.bit_depth) - 1)

    def noise_model(self) -> dict:
        return {"e_per_dn": self.e_per_dn / self.gain, "read_noise_dn": self.read_noise_dn} if self.noise else {}


@dataclass(frozen=True)
class SimTruth:
    """The simulated world where it differs from the rig's belief (see the module docstring)."""

    layout: Layout  # true directions (from the centre), gains (mono), presence
    lights: Lights  # true positions and colours
    camera: SimCamera | None = None  # the true lens and pose (None: the believed camera)
    specular_leak: float | None = None
    diffuse_leak: float | None = None

    @classmethod
    def from_rig(cls, rig, camera_name: str, believed: SimCamera) -> "SimTruth":
        """The truth of a rig file (``messages.rig``): its lights, and its camera ``camera_name`` if it has one."""
        cam, spec, diff = None, None, None
        if camera_name in rig.cameras:
            c = rig.cameras[camera_name]
            cam = SimCamera(c.size[0], c.size[1], intrinsics=tuple(c.intrinsics), pose_rows=tuple(c.pose),
                            distortion=tuple(c.distortion), supersample=believed.supersample)
            spec, diff = c.specular_leak, c.diffuse_leak
        lights = Lights(None if rig.positions is None else np.asarray(rig.positions), tuple(rig.center),
                        np.asarray(rig.channel_gains))
        return cls(rig.layout(), lights, cam, spec, diff)


_RENDERED: dict = {}
_PHOTOGRAPHS: dict = {}  # noise-free photographs of the rendered rig: the same light gives the same picture
PHOTOGRAPHS_MAX_BYTES = 1 << 30  # beyond this, further noise-free photographs are computed each time
LAZY_ABOVE = 40_000_000  # patterns x rendered pixels beyond which each photograph is rendered when taken


def pixel_mean(rays: np.ndarray, s: int) -> np.ndarray:
    """(h s, w s, ...) -> (h, w, ...): the mean of each pixel's s x s rays.

    The same sums in the same order as ``reshape(h, s, w, s, ...).mean(axis=(1, 3))`` (numpy adds strided
    axes in sequence), so the same values, without numpy's slow reduction over two strided axes (4x faster).
    """
    h, w = rays.shape[0] // s, rays.shape[1] // s
    v = rays.reshape(h, s, w, s, *rays.shape[2:])
    acc = v[:, 0, :, 0].copy()
    for i in range(s):
        for j in range(s):
            if i or j:
                acc += v[:, i, :, j]
    acc /= s * s
    return acc


def seed_for(*parts) -> int:
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:8], "little")


class SimRig:
    """One session of one simulated camera."""

    def __init__(self, session: str, camera_name: str, camera: SimCamera, layout: Layout, patterns, bit_depth: int,
                 scene: dict, sensor: SensorParams, truth: SimTruth | None = None, progress=None,
                 exposures: tuple | None = ()):
        """``exposures``: those each light state is photographed at (an HDR set; empty: the sensor's own;
        None: not known in advance, automatic exposure), for when the renderings may go (see
        :meth:`_release_renderings`)."""
        self.session = session
        self.exposures = None if exposures is None else tuple(exposures) or (sensor.exposure_s,)
        self.camera_name = camera_name
        self.camera = camera
        self.layout = layout
        self.sensor = sensor
        self.truth = truth
        self.program = compile_program(layout, patterns, bit_depth)
        render_cam = truth.camera if truth is not None and truth.camera is not None else camera
        self.world = truth.layout if truth is not None else layout
        self.lights = truth.lights if truth is not None else None
        self.emission = self._emission(self.program.levels)
        key = (json.dumps(scene, sort_keys=True), render_cam, self.program.hash, sensor.led_radius_deg,
               id(truth) if truth is not None else None)
        if key not in _RENDERED:  # sessions of the same rig render the same: once is enough
            options = {k: v for k, v in scene.items() if k != "name"}
            _RENDERED.clear()  # one rig's renderings at a time (they can be large)
            _PHOTOGRAPHS.clear()
            if progress is not None:
                progress("scene", 0, 1)
            sc = make_scene(scene.get("name", "orange"), render_cam, **options)
            if len(self.program.patterns) * sc.mask.size > LAZY_ABOVE:
                _RENDERED[key] = (sc, None, None)  # rendered photograph by photograph
            else:
                _RENDERED[key] = (sc, *render_emissions(sc, self.world, self.emission,
                                                       led_radius_deg=sensor.led_radius_deg, lights=self.lights,
                                                       progress=progress))
        self.scene, self.D, self.S = _RENDERED[key]
        self._rendered_key = key
        self.supersample = self.scene.mask.shape[0] // render_cam.height  # a scene may shade per pixel
        spec = truth.specular_leak if truth is not None and truth.specular_leak is not None else sensor.specular_leak
        diff = truth.diffuse_leak if truth is not None and truth.diffuse_leak is not None else sensor.diffuse_leak
        self.leaks = (spec, diff)

    def _emission(self, levels: np.ndarray) -> np.ndarray:
        """What ``levels`` (rows of drive levels, compiled for the believed layout) emit in this world."""
        full_scale = (1 << self.program.bit_depth) - 1
        gains = np.where(self.world.present, self.world.gains, 0.0)
        return np.atleast_2d(np.asarray(levels, float)) / full_scale * gains / self.program.scale

    def radiance(self, pattern: str, polarization: str, levels: np.ndarray | None = None) -> np.ndarray:
        """Radiance through the polarizer for a pattern; ``levels`` other than the program's are rendered.
        The last one is kept: the exposures of an HDR set photograph the same light."""
        key = (pattern, polarization, None if levels is None else np.asarray(levels).tobytes())
        if getattr(self, "_last", None) is not None and self._last[0] == key:
            return self._last[1]
        out = self._radiance(pattern, polarization, levels)
        self._last = (key, out)
        return out

    def _radiance(self, pattern: str, polarization: str, levels: np.ndarray | None) -> np.ndarray:
        i = self.program.index(pattern)
        if self.D is not None and (levels is None or np.array_equal(levels, self.program.levels[i])):
            D, S = self.D[i], self.S[i]
        else:  # rendered when taken; the last rendering is kept: its other polarization needs no new one
            key = (i, None if levels is None else np.asarray(levels).tobytes())
            if getattr(self, "_last_rendered", None) is None or self._last_rendered[0] != key:
                emission = self.emission[i:i + 1] if levels is None else self._emission(levels)
                Ds, Ss = render_emissions(self.scene, self.world, emission,
                                          led_radius_deg=self.sensor.led_radius_deg, lights=self.lights)
                self._last_rendered = (key, Ds[0], Ss[0])
            D, S = self._last_rendered[1:]
        out = combine_polarization(D, S, polarization, specular_leak=self.leaks[0], diffuse_leak=self.leaks[1])
        if self.supersample > 1:  # the sensor integrates the rays of each pixel
            out = pixel_mean(out, self.supersample)
        return out

    def photograph(self, step: int, attempt: int, pattern: str, polarization: str,
                   levels: np.ndarray | None = None, *, exposure_s: float | None = None,
                   bracket: int = 0) -> np.ndarray:
        """One photograph; ``exposure_s`` overrides the sensor's (an HDR bracket, seeded apart by ``bracket``)."""
        s = self.sensor
        exposure_s = s.exposure_s if exposure_s is None else exposure_s
        if not s.noise:  # deterministic: kept, so a later session's photograph costs what a camera's does
            key = (self._rendered_key, pattern, polarization, None if levels is None else np.asarray(levels).tobytes(),
                   exposure_s, s)
            if key in _PHOTOGRAPHS:
                return _PHOTOGRAPHS[key]
            img = expose(self.radiance(pattern, polarization, levels), exposure_s=exposure_s, gain=s.gain,
                         radiance_scale=s.radiance_scale, black_level=s.black_level, bit_depth=s.bit_depth,
                         e_per_dn=s.e_per_dn, read_noise_dn=s.read_noise_dn)
            img.flags.writeable = False  # shared by every session's Frame
            if sum(a.nbytes for a in _PHOTOGRAPHS.values()) + img.nbytes <= PHOTOGRAPHS_MAX_BYTES:
                _PHOTOGRAPHS[key] = img
                self._release_renderings()
            return img
        parts = (self.session, self.camera_name, step, attempt) + ((bracket,) if bracket else ())
        rng = np.random.default_rng(seed_for(*parts))
        return expose(self.radiance(pattern, polarization, levels), exposure_s=exposure_s, gain=s.gain,
                      radiance_scale=s.radiance_scale, black_level=s.black_level, bit_depth=s.bit_depth,
                      e_per_dn=s.e_per_dn, read_noise_dn=s.read_noise_dn, rng=rng)

    def _release_renderings(self) -> None:
        """Once every pattern's photograph in both polarizations at each of the session's exposures is kept,
        the program's renderings serve no photograph of it any more: they go (at 4 MP ~0.45 GB a camera), and
        anything else (other exposures, other levels) is rendered when taken, as for a program too large to
        render at once (to within float32 rounding of the renderings: at most 1 DN)."""
        if self.D is None or self.exposures is None:
            return
        if all((self._rendered_key, p, pol, None, t, self.sensor) in _PHOTOGRAPHS
               for p in self.program.patterns for pol in ("cross", "parallel") for t in self.exposures):
            _RENDERED[self._rendered_key] = (self.scene, None, None)
            self.D = self.S = None
            self._last = None

    def dark_frame(self) -> np.ndarray:
        """A photograph with every LED off: the black level and the read noise (a capped lens, a dark stage)."""
        s = self.sensor
        rng = np.random.default_rng(seed_for(self.session, self.camera_name, "dark")) if s.noise else None
        return expose(np.zeros_like(self.radiance(self.program.patterns[0], "cross")), exposure_s=s.exposure_s,
                      gain=s.gain, radiance_scale=s.radiance_scale, black_level=s.black_level, bit_depth=s.bit_depth,
                      e_per_dn=s.e_per_dn, read_noise_dn=s.read_noise_dn, rng=rng)
