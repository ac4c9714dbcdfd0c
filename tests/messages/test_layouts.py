import json
import math

import numpy as np
import pytest

from lightstage.messages.layouts import (Layout, LayoutError, even_layout, fibonacci_layout, latlong_layout, layout_from_spec,
                              load_layout, solid_angles)


def elevation_deg(layout):
    return np.degrees(np.arcsin(layout.directions[:, 1]))


def test_even_layout_matches_the_seed_sphere():
    lay = even_layout()
    assert lay.n == 156
    near_equator = int(np.sum(np.abs(elevation_deg(lay)) <= 10))
    assert 18 <= near_equator <= 24, near_equator  # the seed: "20 lights around the equator"
    assert np.isclose(lay.weights.sum(), 4 * np.pi)
    # even: every cell within 20 % of the mean solid angle, nearest neighbours 14-17 deg apart
    assert np.all(np.abs(lay.weights / (4 * np.pi / 156) - 1) < 0.2)
    d = lay.directions
    dots = d @ d.T
    np.fill_diagonal(dots, -1)
    nn = np.degrees(np.arccos(dots.max(1)))
    assert 13 < nn.min() and nn.max() < 18


@pytest.mark.parametrize("n", [40, 100, 156, 300])
def test_even_layout_has_exactly_n_lights(n):
    lay = even_layout(n)
    assert lay.n == n and np.allclose(np.linalg.norm(lay.directions, axis=1), 1)


def test_latlong_and_fibonacci():
    ll = latlong_layout(9, 18)
    assert ll.n == 9 * 18 + 2 and np.isclose(ll.weights.sum(), 4 * np.pi)
    fib = fibonacci_layout(200)
    assert fib.n == 200 and np.isclose(fib.weights.sum(), 4 * np.pi)


def test_solid_angles_against_an_analytic_case():
    # the 6 octahedron vertices each own 1/6 of the sphere
    d = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert np.allclose(solid_angles(d), 4 * np.pi / 6)


def test_duplicate_lights_are_named():
    d = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, 1.0]])
    with pytest.raises(LayoutError, match="lights 4 and 5 point the same way"):
        solid_angles(d)


def test_missing_lights_leave_holes():
    lay = even_layout(missing_below_deg=-50.0)
    missing = ~lay.present
    assert missing.sum() > 0 and np.all(elevation_deg(lay)[missing] < -50)
    assert np.all(lay.weights[missing] == 0)
    assert lay.weights.sum() < 4 * np.pi
    assert lay.hash != even_layout().hash


def test_hash_is_stable_and_sensitive():
    a, b = even_layout(), even_layout()
    assert a.hash == b.hash and len(a.hash) == 16
    gains = np.ones(a.n)
    gains[3] = 1.01
    assert a.with_gains(gains).hash != a.hash
    assert even_layout(155).hash != a.hash


def test_dict_roundtrip_and_tamper_check():
    lay = even_layout(missing_below_deg=-60)
    d = json.loads(json.dumps(lay.to_dict()))
    back = Layout.from_dict(d)
    assert back.hash == lay.hash and np.array_equal(back.present, lay.present)
    d["gains"][0] = 2.0
    with pytest.raises(LayoutError, match="hash mismatch"):
        Layout.from_dict(d)


def test_csv_positions_with_subject_offset(tmp_path):
    lay = even_layout(60)
    rows = ["x,y,z,gain,present"] + [f"{x * 100:.6f},{y * 100:.6f},{z * 100:.6f},{1 + 0.01 * i},{int(i != 7)}"
                                     for i, (x, y, z) in enumerate(lay.directions)]
    path = tmp_path / "stage.csv"
    path.write_text("# radius: 100\n# subject_offset: 0, 0, 10\n" + "\n".join(rows) + "\n")
    loaded = load_layout(path)
    assert loaded.n == 60 and loaded.radius == 100
    assert loaded.gains[5] == pytest.approx(1.05) and not loaded.present[7] and loaded.weights[7] == 0
    # directions are from the subject point, 10 cm in front of the centre of a 1 m sphere
    expect = lay.directions * 100 - np.array([0, 0, 10])
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    assert np.allclose(loaded.directions, expect, atol=1e-6)
    parallax = np.degrees(np.arccos(np.clip(np.sum(loaded.directions * lay.directions, 1), -1, 1)))
    assert 4 < parallax.max() < 7  # ~6 deg for a 10 cm offset at 1 m


def test_csv_directions_and_json(tmp_path):
    lay = even_layout(50)
    p = tmp_path / "dirs.csv"
    p.write_text("dir_x,dir_y,dir_z\n" + "\n".join(",".join(f"{c:.9f}" for c in d) for d in lay.directions))
    assert np.allclose(load_layout(p).directions, lay.directions, atol=1e-8)
    j = tmp_path / "stage.json"
    j.write_text(json.dumps({"format": "lightstage-layout/1", "name": "demo", "radius": 1.0,
                             "lights": [{"direction": list(d), "gain": 1.0} for d in lay.directions]}))
    loaded = load_layout(j)
    assert loaded.name == "demo" and np.allclose(loaded.weights, lay.weights)
    assert layout_from_spec(str(j)).hash == loaded.hash


def test_layout_file_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(LayoutError, match="needs columns x,y,z"):
        load_layout(p)
    p.write_text("x,y,z\n1,0,0\n0,1,oops\n")
    with pytest.raises(LayoutError, match="data row 3"):
        load_layout(p)
    with pytest.raises(LayoutError, match="cannot read layout"):
        load_layout(tmp_path / "missing.csv")
    with pytest.raises(LayoutError, match="unknown layout"):
        layout_from_spec("dodecahedron")


def test_layout_specs():
    assert layout_from_spec("even").n == 156
    assert layout_from_spec("even:80").n == 80
    assert layout_from_spec("latlong:5x12").n == 5 * 12 + 2
    assert math.isclose(layout_from_spec("fibonacci:64").weights.sum(), 4 * math.pi)
