"""Session fixtures: the default layout, its programs and tables, simulated captures with ground truth."""

from dataclasses import dataclass

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program
from lightstage.nodes.camera.sim import SimCamera, make_scene, render_patterns
from lightstage.nodes.roughness.estimate import Capture, estimate_maps
from lightstage.nodes.roughness.lut import get_lut
from lightstage.tools.validation.renderer import Sensor, expose


@dataclass
class Simulated:
    scene: object
    program: object
    lut: object
    capture: Capture
    maps: dict

    @property
    def theta(self):
        return np.degrees(self.scene.view_angle())


def simulate(scene, program, lut, *, noise=None, seed=0) -> Simulated:
    """Render, optionally through the sensor model (``noise``: relative shot noise of each object's median
    parallel full-on pixel, see ``tools.validation.renderer.expose``), and estimate."""
    D, S = render_patterns(scene, LAYOUT, program)
    model = scale = saturated = None
    if noise:
        S, Dm, model, scale, saturated = expose(S, D.mean(-1), Sensor(noise=noise), full_index=program.index("full"),
                                                groups=scene.segment, seed=seed)
        D = D * (Dm / np.maximum(D.mean(-1), 1e-30))[..., None]
    cap = Capture({p: S[i] for i, p in enumerate(program.patterns)}, {p: D[i] for i, p in enumerate(program.patterns)},
                  scene.camera.K, scene.camera.pose, noise=model, scale_map=scale, saturated=saturated)
    return Simulated(scene, program, lut, cap, estimate_maps(cap, program, lut).maps)


LAYOUT = even_layout()


@pytest.fixture(scope="session")
def layout():
    return LAYOUT


@pytest.fixture(scope="session")
def iso(layout):
    prog = compile_program(layout, SETS["isotropic"], 16)
    return prog, get_lut(prog, layout)


@pytest.fixture(scope="session")
def aniso(layout):
    prog = compile_program(layout, SETS["anisotropic"], 16)
    return prog, get_lut(prog, layout)


@pytest.fixture(scope="session")
def chart_iso(iso):
    return simulate(make_scene("chart", SimCamera(512, 512)), *iso)


@pytest.fixture(scope="session")
def chart_aniso(aniso):
    return simulate(make_scene("chart", SimCamera(512, 512)), *aniso)
