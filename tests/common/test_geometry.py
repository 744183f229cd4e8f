"""SE(2) helpers: wrapping, frame changes, exact unicycle steps."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from nxtform.geometry import from_frame, integrate_unicycle, to_frame, wrap

finite = st.floats(-50, 50, allow_nan=False)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_range_and_equivalence(a):
    w = float(wrap(a))
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(finite, finite, st.floats(-4, 4), finite, finite)
def test_frame_round_trip(ox, oy, oth, px, py):
    origin = np.array([ox, oy, oth])
    p = np.array([[px, py]])
    back = from_frame(to_frame(p, origin), origin)
    assert np.allclose(back, p, atol=1e-9)


@given(st.floats(-1, 1), st.floats(-3, 3), st.floats(0.001, 2.0))
def test_unicycle_step_matches_fine_integration(v, w, dt):
    pose = np.array([[0.3, -0.2, 0.7]])
    exact = integrate_unicycle(pose, np.array([v]), np.array([w]), dt)
    fine = pose.copy()
    steps = 2000
    for _ in range(steps):
        fine = integrate_unicycle(fine, np.array([v]), np.array([w]), dt / steps)
    assert np.allclose(exact[:, :2], fine[:, :2], atol=1e-9)
    assert math.isclose(float(wrap(exact[0, 2] - fine[0, 2])), 0.0, abs_tol=1e-9)


def test_straight_line_limit():
    pose = np.array([[0.0, 0.0, 0.0]])
    out = integrate_unicycle(pose, np.array([1.0]), np.array([1e-12]), 2.0)
    assert np.allclose(out[0], [2.0, 0.0, 0.0], atol=1e-9)
