"""The vector field: the seed's eqs 4-7 (outside the target's turn exactly; inside it with the
approach gain raised by 1 / D, at most 2x), continuous into the line field, exact rates."""

import math

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from nxtform.control.vectorfield import D_GAIN_MIN, centre_of_rotation, curvature, field
from nxtform.geometry import wrap

K_R = 4.0
offset = st.floats(-2.0, 2.0, allow_nan=False)
heading = st.floats(-math.pi, math.pi)


def seed_theta_d(xc, yc, xt, yt, th, v, w, k_r):
    """Eqs 4-7 of the seed written out directly, for v > 0 and w != 0."""
    xcr, ycr = centre_of_rotation(xt, yt, th, v, w)
    r_t = abs(v / w)
    r_c = math.hypot(xc - xcr, yc - ycr)
    gamma = math.atan2(yc - ycr, xc - xcr)
    e_r = r_c - r_t
    return gamma + math.copysign(1.0, w) * (math.pi / 2 + math.atan(k_r * e_r)), e_r


@given(offset, offset, heading, st.floats(0.05, 0.5), st.floats(0.02, 2.0), st.booleans())
def test_field_equals_seed_equations(dx, dy, th, v, w_abs, ccw):
    """Outside the target's turn (D = r_c / r_t >= 1) the field is the seed's, exactly; inside
    it the seed's with the approach gain k_r / max(D, D_GAIN_MIN), so that a follower inside a
    slow turn closes its lateral error at the target's pace, not at its own slower one."""
    w = w_abs if ccw else -w_abs
    kappa = w / v
    # Stay away from the centre of rotation, where the seed's gamma is undefined.
    d = math.hypot(kappa * dx, 1 - kappa * dy)
    assume(d > 0.05)
    xt, yt = 1.0, -0.5
    xc = xt + math.cos(th) * dx - math.sin(th) * dy
    yc = yt + math.sin(th) * dx + math.cos(th) * dy
    f = field(np.array([dx]), np.array([dy]), np.array([th]), np.array([kappa]), K_R)
    k = K_R / min(max(d, D_GAIN_MIN), 1.0)
    expected, e_r = seed_theta_d(xc, yc, xt, yt, th, v, w, k)
    assert abs(float(wrap(f.theta_d[0] - expected))) < 1e-9
    if d >= 1.0:
        assert k == K_R
    # e_y is the seed's e_r with the sign that makes it "to the left of the path".
    assert math.isclose(f.e_y[0], -math.copysign(1.0, w) * e_r, abs_tol=1e-9)


def test_inside_the_turn_the_gain_is_raised_by_one_over_d_at_most_twice():
    """Followers on the inner side of a turn, at D = 0.9, 0.6, 0.4: the field's approach angle
    atan(k e_y) is taken with k = k_r / 0.9, k_r / 0.6 and k_r / 0.5 (the floor)."""
    kappa = 2.0  # turn radius 0.5 m
    ds = np.array([0.9, 0.6, 0.4])
    dy = (1.0 - ds) / kappa  # straight toward the centre: D = 1 - kappa dy
    f = field(np.zeros(3), dy, np.zeros(3), np.full(3, kappa), K_R)
    tau = np.zeros(3)  # on the line through the target and the centre, the tangent is theta_t
    approach = -wrap(f.theta_d - tau)
    assert np.allclose(np.tan(approach) / f.e_y, K_R / np.array([0.9, 0.6, 0.5]), rtol=1e-9)


@given(offset, offset, heading)
def test_zero_curvature_is_the_line_field(dx, dy, th):
    f = field(np.array([dx]), np.array([dy]), np.array([th]), np.array([0.0]), K_R)
    assert abs(float(wrap(f.theta_d[0] - (th - math.atan(K_R * dy))))) < 1e-12
    assert math.isclose(f.e_y[0], dy, abs_tol=1e-12)


@given(offset, offset, heading)
def test_field_is_continuous_through_zero_curvature(dx, dy, th):
    def at(k):
        return field(np.array([dx]), np.array([dy]), np.array([th]), np.array([k]), K_R).theta_d
    line = at(0.0)
    for k in (1e-6, -1e-6):
        assert abs(float(wrap(at(k) - line)[0])) < 1e-4


@given(offset, offset, heading, st.floats(-3.0, 3.0))
def test_partial_derivatives_match_finite_differences(dx, dy, th, kappa):
    d = math.hypot(kappa * dx, 1 - kappa * dy)
    assume(d > 0.1)
    # The gain's clip has kinks at D = D_GAIN_MIN and D = 1: a difference across one is not a
    # derivative.
    assume(abs(d - D_GAIN_MIN) > 1e-3 and abs(d - 1.0) > 1e-3)
    f = field(np.array([dx]), np.array([dy]), np.array([th]), np.array([kappa]), K_R)
    h = 1e-6

    def th_d(x, y):
        f = field(np.array([x]), np.array([y]), np.array([th]), np.array([kappa]), K_R)
        return f.theta_d[0]

    num_x = float(wrap(th_d(dx + h, dy) - th_d(dx - h, dy))) / (2 * h)
    num_y = float(wrap(th_d(dx, dy + h) - th_d(dx, dy - h))) / (2 * h)
    assert math.isclose(f.dtheta_ddx[0], num_x, rel_tol=1e-4, abs_tol=1e-4)
    assert math.isclose(f.dtheta_ddy[0], num_y, rel_tol=1e-4, abs_tol=1e-4)


def test_on_the_path_the_field_is_the_tangent():
    # Followers on the target's own circle, anywhere around it: heading = circle tangent.
    kappa = 1 / 0.9
    ang = np.linspace(-3, 3, 13)
    # Offsets in the target frame of points on the circle through the target (centre at 1/k).
    dx = np.sin(ang) / kappa
    dy = (1 - np.cos(ang)) / kappa
    f = field(dx, dy, np.zeros_like(dx), np.full_like(dx, kappa), K_R)
    assert np.allclose(f.e_y, 0.0, atol=1e-12)
    assert np.allclose(wrap(f.theta_d - ang), 0.0, atol=1e-12)


def test_singularity_at_the_centre_of_rotation():
    # r_c -> 0: the follower sits on the centre; the field heads for the target, finite rates.
    kappa = 2.0
    f = field(np.array([0.0]), np.array([0.5]), np.array([0.3]), np.array([kappa]), K_R)
    assert bool(f.at_centre[0])
    assert np.isfinite(f.theta_d).all() and np.isfinite(f.dtheta_ddx).all()
    assert abs(float(wrap(f.theta_d[0] - (0.3 - math.pi / 2)))) < 1e-12  # toward the target


def test_sgn_zero_standing_target_uses_line_field():
    k = curvature(np.array([0.0, 0.0, 0.2]), np.array([0.0, 1.0, 0.0]))
    assert np.array_equal(k, [0.0, 0.0, 0.0])
    assert centre_of_rotation(0.0, 0.0, 0.0, 0.2, 0.0) == (np.inf, np.inf)
