"""The simulated rig as a camera sees it: one session's photographs, deterministic.

:class:`SimRig` is what the ``sim`` camera backend runs, and what tests run
in-process to get the very same frames: scene, program and per-pattern
renderings are made once per session; each photograph is then the
polarization mix of the cached rendering, exposed by the sensor model with
noise seeded from (session, camera, step, attempt).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from messages.layouts import Layout
from messages.patterns import compile_program
from .render import combine_polarization, expose, render_emissions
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


_RENDERED: dict = {}


def seed_for(*parts) -> int:
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:8], "little")


class SimRig:
    """One session of one simulated camera."""

    def __init__(self, session: str, camera_name: str, camera: SimCamera, layout: Layout, patterns, bit_depth: int,
                 scene: dict, sensor: SensorParams):
        self.session = session
        self.camera_name = camera_name
        self.camera = camera
        self.layout = layout
        self.sensor = sensor
        self.program = compile_program(layout, patterns, bit_depth)
        key = (json.dumps(scene, sort_keys=True), camera, self.program.hash, sensor.led_radius_deg)
        if key not in _RENDERED:  # sessions of the same rig render the same: once is enough
            options = {k: v for k, v in scene.items() if k != "name"}
            sc = make_scene(scene.get("name", "orange"), camera, **options)
            _RENDERED.clear()  # one rig's renderings at a time (they can be large)
            _RENDERED[key] = (sc, *render_emissions(sc, layout, self.program.emission,
                                                   led_radius_deg=sensor.led_radius_deg))
        self.scene, self.D, self.S = _RENDERED[key]

    def radiance(self, pattern: str, polarization: str, levels: np.ndarray | None = None) -> np.ndarray:
        """Radiance through the polarizer for a pattern; ``levels`` other than the program's are rendered."""
        i = self.program.index(pattern)
        if levels is None or np.array_equal(levels, self.program.levels[i]):
            D, S = self.D[i], self.S[i]
        else:
            emission = np.asarray(levels, float) / ((1 << self.program.bit_depth) - 1) * self.layout.gains \
                / self.program.scale
            Ds, Ss = render_emissions(self.scene, self.layout, emission[None],
                                      led_radius_deg=self.sensor.led_radius_deg)
            D, S = Ds[0], Ss[0]
        return combine_polarization(D, S, polarization, specular_leak=self.sensor.specular_leak,
                                    diffuse_leak=self.sensor.diffuse_leak)

    def photograph(self, step: int, attempt: int, pattern: str, polarization: str,
                   levels: np.ndarray | None = None, *, exposure_s: float | None = None,
                   bracket: int = 0) -> np.ndarray:
        """One photograph; ``exposure_s`` overrides the sensor's (an HDR bracket, seeded apart by ``bracket``)."""
        s = self.sensor
        parts = (self.session, self.camera_name, step, attempt) + ((bracket,) if bracket else ())
        rng = np.random.default_rng(seed_for(*parts)) if s.noise else None
        return expose(self.radiance(pattern, polarization, levels),
                      exposure_s=s.exposure_s if exposure_s is None else exposure_s, gain=s.gain,
                      radiance_scale=s.radiance_scale, black_level=s.black_level, bit_depth=s.bit_depth,
                      e_per_dn=s.e_per_dn, read_noise_dn=s.read_noise_dn, rng=rng)

    def dark_frame(self) -> np.ndarray:
        """A photograph with every LED off: the black level and the read noise (a capped lens, a dark stage)."""
        s = self.sensor
        rng = np.random.default_rng(seed_for(self.session, self.camera_name, "dark")) if s.noise else None
        return expose(np.zeros_like(self.radiance(self.program.patterns[0], "cross")), exposure_s=s.exposure_s,
                      gain=s.gain, radiance_scale=s.radiance_scale, black_level=s.black_level, bit_depth=s.bit_depth,
                      e_per_dn=s.e_per_dn, read_noise_dn=s.read_noise_dn, rng=rng)
