"""The fixture check's parallax model (tools/calibration/check.py)."""

import numpy as np

from lightstage.tools.calibration.check import seen_from_centre


def test_from_the_centre_a_direction_is_itself():
    d = np.array([[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])
    assert np.allclose(seen_from_centre(np.zeros((2, 3)), d, (0, 0, 0), 1.0), d)


def test_off_centre_the_ray_meets_the_led_sphere_where_the_centre_sees_it():
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.1, 0.1, (50, 3))
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c, R = np.array([0.01, -0.02, 0.0]), 1.2
    seen = seen_from_centre(X, d, c, R)
    P = c + R * seen  # on the sphere, and on the ray from X along d (ahead of X)
    along = np.sum((P - X) * d, axis=1)
    assert np.all(along > 0)
    assert np.allclose(np.linalg.norm(np.cross(P - X, d), axis=1), 0, atol=1e-9)
