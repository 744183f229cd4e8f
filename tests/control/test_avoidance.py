"""Avoidance: the obstacle field's shape, the safety filter's guarantee, and closed-loop runs."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nxtform.control.avoidance import (
    ObstacleField,
    SafetyFilter,
    obstacle_clearance,
    steer_to_heading,
    wall_bound_sides,
)
from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import LinePath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.geometry import integrate_unicycle, wrap

R = 0.09  # robot radius, as in configs/fleet.yaml
MARGIN = 0.03  # SafetyFilter's default d_margin
D_MIN = 2 * R + MARGIN
T = 0.3  # SafetyFilter's default horizon


def pair_distances(pose):
    d = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
    d[np.eye(len(pose), dtype=bool)] = np.inf
    return d


def rect_clearance(xy, rect):
    """Distance to an axis-aligned rectangle from a dense sampling of its boundary (outside)."""
    x0, y0, x1, y1 = rect
    t = np.linspace(0.0, 1.0, 2001)
    edge = np.concatenate([
        np.stack([x0 + (x1 - x0) * t, np.full_like(t, y0)], 1),
        np.stack([x0 + (x1 - x0) * t, np.full_like(t, y1)], 1),
        np.stack([np.full_like(t, x0), y0 + (y1 - y0) * t], 1),
        np.stack([np.full_like(t, x1), y0 + (y1 - y0) * t], 1),
    ])
    return np.linalg.norm(xy[:, None, :] - edge[None], axis=-1).min(axis=1)


# ------------------------------------------------------------------------ obstacle geometry


def test_clearance_to_circles_and_rectangles():
    circles = np.array([[1.0, 0.0, 0.2]])
    rects = np.array([[2.0, -1.0, 3.0, 1.0]])
    xy = np.array([[0.0, 0.0], [1.0, 0.1], [2.5, 0.0], [2.5, 0.9], [3.5, 2.0], [1.9, 0.0]])
    got = obstacle_clearance(xy, circles, rects)
    expected = [0.8, -0.1, -0.5, -0.1, math.hypot(0.5, 1.0), 0.1]
    assert np.allclose(got, expected, atol=1e-12)
    assert np.all(obstacle_clearance(xy, None, None) == np.inf)


@given(st.lists(st.tuples(st.floats(-1.0, 4.0), st.floats(-2.0, 3.0)), min_size=1, max_size=8))
def test_rectangle_clearance_outside_matches_the_nearest_boundary_point(points):
    rect = (0.5, -0.5, 2.0, 1.0)
    xy = np.array(points)
    got = obstacle_clearance(xy, None, np.array([rect]))
    outside = got > 0
    assert np.allclose(got[outside], rect_clearance(xy[outside], rect), atol=1e-3)


def test_invalid_obstacles_are_errors():
    with pytest.raises(ValueError, match="radii"):
        ObstacleField(np.array([[0.0, 0.0, -0.1]]), None, np.full(1, R))
    with pytest.raises(ValueError, match="min <= max"):
        SafetyFilter(np.full(1, R)).apply(
            np.zeros((1, 3)), np.zeros(1), np.zeros(1), np.ones(1, bool),
            rects=np.array([[1.0, 0.0, 0.0, 1.0]]),
        )


# --------------------------------------------------------------------------- obstacle field


def one_circle_field(**kw):
    return ObstacleField(np.array([[0.0, 0.0, 0.1]]), None, np.full(1, R), **kw)


R_A = 0.1 + R + 0.05  # orbit radius with the default margin


def test_weight_is_one_inside_the_orbit_zero_beyond_influence_and_falls_smoothly():
    # Robots on the -x axis, desired heading +x: the obstacle at the origin is dead ahead.
    dist = np.array([R_A - 0.05, R_A, R_A + 0.1, R_A + 0.2, R_A + 0.34, R_A + 0.36, 2.0])
    weights = []
    for d in dist:
        f = one_circle_field()
        _, wgt = f.blend(np.array([[-d, 0.0, 0.0]]), np.zeros(1))
        weights.append(wgt[0])
    weights = np.array(weights)
    assert weights[0] == 1.0 and weights[1] == 1.0
    assert np.all(np.diff(weights) <= 0.0) and 0.0 < weights[3] < weights[2] < 1.0
    assert weights[5] == 0.0 and weights[6] == 0.0


def test_released_once_the_obstacle_is_behind():
    f = one_circle_field()
    # Just past the obstacle (inside R_a), heading on along +x: no pull back toward it.
    pose = np.array([[0.05, -0.2, 0.0]])
    theta, wgt = f.blend(pose, np.zeros(1))
    assert wgt[0] == 0.0 and theta[0] == 0.0
    # Same place, desired heading back toward the obstacle: the field takes over.
    theta, wgt = f.blend(pose, np.array([math.pi]))
    assert wgt[0] == 1.0


@pytest.mark.parametrize(("offset_y", "ccw"), [(-0.02, True), (0.02, False)])
def test_on_the_orbit_the_heading_is_the_tangent_on_the_passing_side(offset_y, ccw):
    # On R_a, approaching along +x, just right (below) or left (above) of the centre line.
    gamma = math.atan2(offset_y, -1.0)
    pose = np.array([[R_A * math.cos(gamma), R_A * math.sin(gamma), 0.0]])
    f = one_circle_field()
    theta, wgt = f.blend(pose, np.zeros(1))
    assert wgt[0] == 1.0
    tangent = gamma + (math.pi / 2 if ccw else -math.pi / 2)
    assert abs(float(wrap(theta[0] - tangent))) < 1e-9
    assert f.side[0, 0] == (1.0 if ccw else -1.0)


def test_side_is_hysteretic_on_a_noisy_head_on_approach():
    f = one_circle_field()
    rng = np.random.default_rng(0)
    pose = np.array([[-0.4, 0.0, 0.0]])
    sides = []
    for _ in range(200):
        f.blend(pose, rng.normal(0.0, math.radians(5.0), 1))
        sides.append(f.side[0, 0])
    assert len(set(sides)) == 1 and sides[0] != 0.0
    # Without the memory, the same noise picks both sides (the test above is not vacuous).
    fresh = set()
    for _ in range(50):
        g = one_circle_field()
        g.blend(pose, rng.normal(0.0, math.radians(5.0), 1))
        fresh.add(g.side[0, 0])
    assert fresh == {1.0, -1.0}
    # A clear reversal of the desired heading's side does switch it.
    f.blend(pose, np.array([sides[0] * math.radians(40.0)]))
    assert f.side[0, 0] == -sides[0]


def test_a_rebuilt_field_keeps_the_sides_chosen_on_the_one_it_replaces():
    """The stage rebuilds the field when a robot is lost, coasts or comes back: a robot
    passing a post keeps the side it chose, though from where it stands now it would choose
    the other (`--sim full` mission 13: r2 turned back the long way round two posts)."""
    post, lost = [0.0, 0.0, 0.1], [2.0, 1.0, R]
    pose = np.array([[-0.4, 0.0, 0.0], [3.0, 2.5, 0.0]])
    now = np.array([math.radians(-10.0), 0.0])
    old = ObstacleField(np.array([post, lost]), None, np.full(2, R), posts=1)
    old.blend(pose, np.array([math.radians(20.0), 0.0]))
    chosen = old.side[0, 0]
    old.blend(pose, now)
    assert chosen != 0.0 and old.side[0, 0] == chosen  # held by the hysteresis
    for circles in ([post], [post, [2.01, 1.0, R]]):  # the robot back; still lost, coasting
        fresh = ObstacleField(np.array(circles), None, np.full(2, R), posts=1)
        fresh.blend(pose, now)
        assert fresh.side[0, 0] == -chosen  # chosen afresh: the other side
        kept = ObstacleField(np.array(circles), None, np.full(2, R), posts=1)
        kept.carry_sides(old)
        kept.blend(pose, now)
        assert kept.side[0, 0] == chosen
    # An obstacle that is not one of the old field's (another post) starts afresh.
    other = ObstacleField(np.array([[0.0, 0.0, 0.12]]), None, np.full(2, R))
    other.carry_sides(old)
    other.blend(pose, now)
    assert other.side[0, 0] == -chosen


def test_blend_is_per_robot():
    """Vectorised over robots: the same as blending each robot alone."""
    circles = np.array([[0.0, 0.0, 0.1], [0.6, 0.3, 0.15]])
    rects = np.array([[-1.0, 0.5, 1.0, 0.6]])
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-0.8, 0.8, 30), rng.uniform(-0.5, 0.6, 30),
                             rng.uniform(-3, 3, 30)])
    theta_d = rng.uniform(-3, 3, 30)
    together, w_all = ObstacleField(circles, rects, np.full(30, R)).blend(poses, theta_d)
    assert 5 < np.count_nonzero(w_all) < 30
    for i in range(30):
        alone, w1 = ObstacleField(circles, rects, np.full(1, R)).blend(
            poses[i : i + 1], theta_d[i : i + 1]
        )
        assert w1[0] == pytest.approx(w_all[i], abs=1e-12)
        assert abs(float(wrap(alone[0] - together[i]))) < 1e-12


@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-4.0, 4.0),
                          st.floats(-4.0, 4.0)), min_size=1, max_size=10))
def test_blend_is_finite_and_bounded_everywhere(rows):
    """Anywhere, inside obstacles and on a circle's centre included: a heading and 0 <= w <= 1."""
    data = np.array([*rows, (0.0, 0.0, 0.0, 1.0), (0.5, 0.05, 0.0, 2.0)])
    field = ObstacleField(np.array([[0.0, 0.0, 0.1]]), np.array([[0.4, 0.0, 0.6, 0.1]]),
                          np.full(len(data), R))
    poses = data[:, :3]
    theta, wgt = field.blend(poses, data[:, 3])
    assert np.all(np.isfinite(theta)) and np.all((wgt >= 0.0) & (wgt <= 1.0))
    free = wgt == 0.0
    assert np.allclose(wrap(theta[free] - data[free, 3]), 0.0, atol=1e-9)
    assert np.all(wgt[-2:] == 1.0)  # at the circle's centre, inside the block


def test_steer_to_heading_with_zero_weight_is_the_controller():
    ctrl = VectorFieldController()
    refs = slot_states(LinePath((0.0, 0.0), 0.0, 0.12).state(1.0), np.zeros((3, 2)))
    poses = np.array([[0.0, 0.1, 0.3], [0.2, -0.1, -0.2], [0.1, 0.0, 1.0]])
    out = ctrl.compute(poses, refs)
    theta_d = poses[:, 2] - out.e_theta
    v, w = steer_to_heading(out, poses, theta_d, np.zeros(3), ctrl.k_theta)
    assert np.allclose(v, out.v, atol=1e-12) and np.allclose(w, out.w, atol=1e-12)


def run_line_past_obstacle(circles, rects, speed=0.12, steps=2500, dt=0.02):
    """A robot on a LinePath along +x from the origin, with the obstacle field in the loop."""
    path = LinePath((0.0, 0.0), 0.0, speed)
    field = ObstacleField(circles, rects, np.full(1, R))
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(1, 0.028), np.full(1, 0.12))
    pose = np.zeros((1, 3))
    log = []
    for k in range(steps):
        out = ctrl.compute(pose, slot_states(path.state(k * dt), np.zeros((1, 2))))
        theta, wgt = field.blend(pose, pose[:, 2] - out.e_theta)
        v, w = steer_to_heading(out, pose, theta, wgt, ctrl.k_theta)
        v, w, _ = bases.saturate(v, w, np.full(1, 15.0), 0.35)
        pose = integrate_unicycle(pose, v, w, dt)
        clear = obstacle_clearance(pose[:, :2], circles, rects)[0] - R
        log.append((k * dt, pose[0, 0], pose[0, 1], clear, out.e_y[0], out.e_l[0]))
    return np.array(log)


@pytest.mark.parametrize(
    ("circles", "rects", "side", "margin"),
    [
        (np.array([[1.0, 0.0, 0.1]]), None, -1.0, 0.05),  # dead ahead: passes on the right
        (np.array([[1.0, 0.03, 0.1]]), None, -1.0, 0.05),  # a bit left of the path: right
        (np.array([[1.0, -0.03, 0.12]]), None, 1.0, 0.05),  # a bit right of it: left
        (None, np.array([[0.9, -0.1, 1.1, 0.1]]), -1.0, 0.05),  # a block across the path
        # A bit left of the path, but a wall 0.13 m below the post closes the right: the
        # way between them is narrower than the robot, so it passes left (and vice versa),
        # crossing in front of the post: the field's 5 cm is not kept on that turn (3.1 cm
        # here; in a flight the safety filter keeps its own 3 cm).
        (np.array([[1.0, 0.03, 0.1]]), np.array([[0.6, -0.6, 1.4, -0.2]]), 1.0, 0.025),
        (np.array([[1.0, -0.03, 0.12]]), np.array([[0.6, 0.22, 1.4, 0.6]]), -1.0, 0.025),
    ],
)
def test_passes_an_obstacle_on_a_line_with_margin_and_rejoins(circles, rects, side, margin):
    log = run_line_past_obstacle(circles, rects)
    t, x, y, clear, e_y, e_l = log.T
    assert clear.min() >= margin  # the field's margin_m, or less where it crosses
    abeam = np.argmin(np.abs(x - 1.0))
    assert np.sign(y[abeam]) == side and abs(y[abeam]) > 0.2
    # Back on the path and on its slot within 2 cm, and staying there, by the end.
    off = np.nonzero((np.abs(e_y) >= 0.02) | (e_l >= 0.02))[0]
    assert t[off[-1]] < 30.0, f"still {abs(e_y[-1]):.3f} m off the path at the end"


def test_a_post_against_a_wall_keeps_its_open_side_through_a_flip():
    """The breaker's flip sends a robot round its obstacles the other way, except a post
    against a wall: its other side is the gap. A free post's side is flipped."""
    circles = np.array([[1.0, 0.03, 0.1], [1.0, 1.5, 0.1]])  # against the wall; free
    wall = np.array([[0.6, -0.6, 1.4, -0.2]])
    assert np.allclose(wall_bound_sides(circles, wall, 0.28), [-1j, 0.0])
    assert np.allclose(wall_bound_sides(circles, wall, 0.12), [0.0, 0.0])  # 0.13 m: open
    field = ObstacleField(circles, wall, np.full(2, R))
    poses = np.array([[0.7, 0.0, 0.0], [0.7, 1.5, 0.0]])
    field.blend(poses, np.zeros(2))
    before = field.side[:, :2].copy()
    assert before[0, 0] == -1.0 and before[1, 1] != 0.0  # each engaged with its own post
    field.flip(np.ones(2, dtype=bool))
    field.blend(poses, np.zeros(2))
    assert field.side[0, 0] == before[0, 0] and field.side[1, 1] == -before[1, 1]


def test_a_gap_a_robot_can_squeeze_through_is_left_open():
    """Only a gap narrower than the safety filter lets a robot through (its width plus the
    filter's 3 cm on both sides, 0.24 m) binds the post's side; a 0.27 m one, tight for the
    field's orbits but open, is passed by h x u (plain mission 40's row had a slot in one)."""
    wall = np.array([[0.0, 3.0, 4.0, 4.0]])  # the arena's top edge
    for gap, bound in ((0.23, True), (0.27, False)):
        post = np.array([[2.0, 3.0 - gap - 0.08, 0.08]])
        field = ObstacleField(post, wall, np.full(1, R))
        assert bool(field._wall_bound[0]) == bound


def test_a_robot_standing_lost_by_a_wall_does_not_bind_its_side():
    """The circles after the `posts` first are robots standing lost (the avoidance stage's
    map): they come and go, and a wall never binds their side; a post's it does."""
    wall = np.array([[0.0, 3.0, 4.0, 4.0]])
    circles = np.array([[1.0, 2.8, 0.08], [3.0, 2.8, R]])  # a post, a lost robot: 0.12 m
    field = ObstacleField(circles, wall, np.full(2, R), posts=1)
    assert field._wall_bound[:2].tolist() == [True, False]
    assert ObstacleField(circles, wall, np.full(2, R))._wall_bound[:2].tolist() == [True, True]


# ---------------------------------------------------------------------------- safety filter


def check_guarantee(poses, v_in, v, w, radius, circles=None, rects=None, horizon=T):
    """After the filter: over the horizon (and any shorter tick), pair distances and obstacle
    clearances stay at least min(d_min, their value now): also with (v, w) scaled together."""
    n = len(poses)
    pmin = radius[:, None] + radius[None, :] + MARGIN
    d0 = pair_distances(poses)
    c0 = obstacle_clearance(poses[:, :2], circles, rects) if circles is not None else None
    assert np.all(np.abs(v) <= np.abs(v_in) + 1e-15)
    assert np.all(v * v_in >= 0.0)
    for scale in (1.0, 0.6):
        for t in (horizon / 6, horizon / 2, horizon):
            p = integrate_unicycle(poses, v * scale, w * scale, t)
            d = pair_distances(p)
            bound = np.minimum(pmin, d0) - 1e-9
            bad = d < bound
            assert not bad.any(), f"pairs {np.argwhere(bad).tolist()} at t={t}: {d[bad]}"
            if c0 is not None:
                c = obstacle_clearance(p[:, :2], circles, rects)
                assert np.all(c >= np.minimum(radius + MARGIN, c0) - 1e-9)
    assert n == len(v)


robots = st.integers(2, 6).flatmap(
    lambda n: st.tuples(
        st.lists(st.tuples(st.floats(0.0, 0.7), st.floats(0.0, 0.7),
                           st.floats(-math.pi, math.pi)), min_size=n, max_size=n),
        st.lists(st.floats(-0.5, 0.5), min_size=n, max_size=n),
        st.lists(st.floats(-8.0, 8.0), min_size=n, max_size=n),
        st.lists(st.floats(0.05, 0.12), min_size=n, max_size=n),
    )
)


@settings(max_examples=400)
@given(robots, st.booleans(), st.booleans(), st.sampled_from([0.1, 0.3, 1.0]))
def test_filter_keeps_predicted_distances_above_d_min(case, with_obstacles, by_priority,
                                                      horizon):
    poses, v_in, w_in, radius = (np.array(a) for a in case)
    n = len(poses)
    circles = np.array([[0.35, 0.35, 0.08]]) if with_obstacles else None
    rects = np.array([[0.8, 0.0, 0.9, 0.7]]) if with_obstacles else None
    sf = SafetyFilter(radius, horizon_s=horizon)
    prio = np.arange(n)[::-1].astype(float) if by_priority else None
    v, w, limited = sf.apply(poses, v_in, w_in, np.ones(n, bool), circles, rects, prio)
    check_guarantee(poses, v_in, v, w, radius, circles, rects, horizon)
    assert np.array_equal(limited, (v != v_in) | (w != w_in))


def test_close_configurations_are_actually_limited():
    """The property above is not vacuous: most random close scenes need the filter."""
    rng = np.random.default_rng(5)
    limited_any = 0
    for _ in range(50):
        poses = np.column_stack([rng.uniform(0, 0.5, 4), rng.uniform(0, 0.5, 4),
                                 rng.uniform(-3, 3, 4)])
        _, _, lim = SafetyFilter(np.full(4, R)).apply(
            poses, rng.uniform(0.1, 0.4, 4), rng.uniform(-2, 2, 4), np.ones(4, bool))
        limited_any += bool(lim.any())
    assert limited_any > 40


@given(st.lists(st.tuples(st.floats(-0.4, 0.4), st.floats(-5.0, 5.0)), min_size=1, max_size=12))
def test_far_apart_commands_pass_unchanged(cmds):
    n = len(cmds)
    v_in, w_in = (np.array(c) for c in zip(*cmds, strict=True))
    grid = np.arange(n)
    poses = np.column_stack([1.2 * (grid % 4), 1.2 * (grid // 4), np.linspace(-3, 3, n)])
    circles = np.array([[-1.0, -1.0, 0.2]])
    v, w, limited = SafetyFilter(np.full(n, R)).apply(poses, v_in, w_in, np.ones(n, bool),
                                                      circles)
    assert np.array_equal(v, v_in) and np.array_equal(w, w_in) and not limited.any()


def test_robots_away_from_a_close_pair_are_untouched():
    poses = np.array([[0.0, 0.0, 0.0], [0.22, 0.0, math.pi], [2.0, 0.0, 0.0], [3.0, 1.0, 1.0]])
    v_in = np.array([0.2, 0.2, 0.3, 0.3])
    w_in = np.array([0.0, 0.0, 0.5, -1.0])
    v, w, limited = SafetyFilter(np.full(4, R)).apply(poses, v_in, w_in, np.ones(4, bool))
    assert limited.tolist() == [True, True, False, False]
    assert v[2:].tolist() == [0.3, 0.3] and w[2:].tolist() == [0.5, -1.0]


def test_never_stops_a_robot_that_moves_away():
    # Already closer than d_min: the one driving away keeps its speed, the other is stopped.
    poses = np.array([[0.0, 0.0, math.pi], [0.15, 0.0, math.pi]])
    v, w, limited = SafetyFilter(np.full(2, R)).apply(
        poses, np.array([0.3, 0.3]), np.array([0.2, 0.0]), np.ones(2, bool))
    assert v[0] == 0.3 and w[0] == 0.2 and not limited[0]
    assert v[1] == 0.0 and limited[1]
    # Reversing away counts too.
    v, _, _ = SafetyFilter(np.full(2, R)).apply(
        poses, np.array([-0.2, -0.2]), np.zeros(2), np.ones(2, bool))
    assert v[1] == -0.2


def test_turning_in_place_is_never_limited():
    poses = np.array([[0.0, 0.0, 0.0], [0.15, 0.0, math.pi]])  # closer than d_min
    v, w, limited = SafetyFilter(np.full(2, R)).apply(
        poses, np.zeros(2), np.array([2.0, -3.0]), np.ones(2, bool))
    assert v.tolist() == [0.0, 0.0] and w.tolist() == [2.0, -3.0] and not limited.any()


def test_blocked_head_on_pair_both_turn_right():
    """At d_min, facing each other: neither may drive on; both turn to their right."""
    poses = np.array([[0.0, 0.0, 0.0], [D_MIN, 0.0, math.pi]])
    v, w, limited = SafetyFilter(np.full(2, R)).apply(
        poses, np.array([0.2, 0.2]), np.zeros(2), np.ones(2, bool))
    assert v.tolist() == [0.0, 0.0] and limited.all()
    assert w[0] == pytest.approx(-1.5) and w[1] == pytest.approx(-1.5)


def test_priority_decides_who_takes_the_slack():
    poses = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, math.pi]])
    cmd = np.array([0.4, 0.4]), np.zeros(2), np.ones(2, bool)
    v, _, _ = SafetyFilter(np.full(2, R)).apply(poses, *cmd)
    assert v[1] > v[0] > 0.0  # default: the lower index yields
    v, _, _ = SafetyFilter(np.full(2, R)).apply(poses, *cmd, priority=np.array([1.0, 0.0]))
    assert v[0] > v[1] > 0.0


def test_inactive_robot_stands_still_and_is_an_obstacle():
    poses = np.array([[0.0, 0.0, 0.0], [0.21, 0.0, 0.0]])
    v, w, limited = SafetyFilter(np.full(2, R)).apply(
        poses, np.array([0.3, 0.3]), np.array([0.0, 1.0]), np.array([True, False]))
    assert v.tolist() == [0.0, 0.0] and w[1] == 0.0 and limited.tolist() == [True, True]


def test_a_robot_without_a_pose_is_stopped_and_ignored():
    poses = np.array([[0.0, 0.0, 0.0], [np.nan, np.nan, np.nan], [1.0, 1.0, 0.0]])
    v_in, w_in = np.array([0.2, 0.2, 0.2]), np.array([0.1, 0.5, -0.1])
    for active in (np.ones(3, bool), np.array([True, False, True])):
        v, w, limited = SafetyFilter(np.full(3, R)).apply(poses, v_in, w_in, active)
        assert v.tolist() == [0.2, 0.0, 0.2] and w.tolist() == [0.1, 0.0, -0.1]
        assert limited.tolist() == [False, True, False]


def goal_seek(pose, goals, v_max=0.2):
    """Plain goal seeking: head for the goal, slow down near it."""
    dx, dy = (goals - pose[:, :2]).T
    dist = np.hypot(dx, dy)
    err = wrap(np.arctan2(dy, dx) - pose[:, 2])
    v = np.minimum(v_max, 0.8 * dist) * np.clip(np.cos(err), 0.2, 1.0)
    w = 3.0 * err
    there = dist < 0.01
    return np.where(there, 0.0, v), np.where(there, 0.0, w)


def swap(pose, goals, seconds, dt=0.02, noise_m=0.0):
    """Goal seeking through the safety filter; min true pair distance and arrival time."""
    n = len(pose)
    sf = SafetyFilter(np.full(n, R))
    rng = np.random.default_rng(0)
    closest, arrived = np.inf, None
    for k in range(int(seconds / dt)):
        seen = pose + rng.normal(0.0, noise_m, pose.shape)
        v, w = goal_seek(seen, goals)
        v, w, _ = sf.apply(seen, v, w, np.ones(n, bool))
        pose = integrate_unicycle(pose, v, w, dt)
        closest = min(closest, float(pair_distances(pose).min()))
        if arrived is None and np.all(np.hypot(*(pose[:, :2] - goals).T) < 0.05):
            arrived = (k + 1) * dt
    return closest, arrived


@pytest.mark.parametrize("lateral", [0.0, 0.02, -0.05])
def test_head_on_swap_keeps_d_min_and_does_not_deadlock(lateral):
    start = np.array([[0.0, 0.0, 0.0], [1.5, lateral, math.pi]])
    closest, arrived = swap(start, start[::-1, :2].copy(), seconds=30.0)
    assert closest >= D_MIN - 1e-9
    assert closest < D_MIN + 0.02  # they did have to get past each other
    assert arrived is not None and arrived < 20.0


def test_head_on_swap_with_noisy_poses_never_touches():
    start = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, math.pi]])
    closest, arrived = swap(start, start[::-1, :2].copy(), seconds=30.0, noise_m=0.005)
    assert closest >= 2 * R + 0.01  # 5 mm noise eats part of the 3 cm margin, not all of it
    assert arrived is not None and arrived < 20.0


def test_four_robots_cross_through_the_centre():
    a = np.arange(4) * math.pi / 2
    start = np.column_stack([0.8 * np.cos(a), 0.8 * np.sin(a), a + math.pi])
    closest, arrived = swap(start, -start[:, :2], seconds=70.0)
    assert closest >= D_MIN - 1e-9
    assert arrived is not None and arrived < 60.0


@pytest.mark.parametrize(("kind", "n", "offset_y"), [("row", 3, 0.0), ("row", 3, 0.15),
                                                     ("wedge", 5, 0.0)])
def test_formation_passes_an_obstacle_through_field_and_filter(kind, n, offset_y):
    """The whole chain: field -> steer -> safety filter -> saturation, robots abreast."""
    dt = 0.02
    path = LinePath((0.0, 0.0), 0.0, 0.12)
    slots = FormationSpec("f", kind, spacing_m=0.3).slots_for(n)
    circles = np.array([[1.5, offset_y, 0.1]])
    radius = np.full(n, R)
    field, safety = ObstacleField(circles, None, radius), SafetyFilter(radius)
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(n, 0.028), np.full(n, 0.12))
    pose = slot_states(path.state(0.0), slots)[:, :3].copy()
    closest, clearance, e_l = np.inf, np.inf, []
    for k in range(int(45.0 / dt)):
        out = ctrl.compute(pose, slot_states(path.state(k * dt), slots))
        theta, wgt = field.blend(pose, pose[:, 2] - out.e_theta)
        v, w = steer_to_heading(out, pose, theta, wgt, ctrl.k_theta)
        v, w, _ = safety.apply(pose, v, w, np.ones(n, bool), circles)
        v, w, _ = bases.saturate(v, w, np.full(n, 15.0), 0.35)
        pose = integrate_unicycle(pose, v, w, dt)
        closest = min(closest, float(pair_distances(pose).min()))
        clearance = min(clearance, float(obstacle_clearance(pose[:, :2], circles, None).min()))
        e_l.append(out.e_l.max())
    assert closest >= D_MIN - 1e-9
    assert clearance - R >= MARGIN - 1e-9  # the filter's hard margin (the field's may give)
    assert max(e_l[-250:]) < 0.02  # every robot back on its slot for the last 5 s


def test_field_leaves_out_a_wall_the_way_to_a_near_reference_stays_clear_of():
    # A robot parking 3 cm from its slot, 0.23 m from the arena's edge (a wall), heading for
    # the slot toward the wall: the straight way stays outside the orbit (r + margin = 0.14),
    # so the wall does not bend it (bent, it stood 3 cm off its slot to the end, scenario 15).
    wall = np.array([[4.0, 0.0, 5.0, 3.0]])
    f = ObstacleField(None, wall, np.array([0.09]))
    pose = np.array([[3.77, 1.5, 0.0]])
    _, bent = f.blend(pose, np.array([0.0]))
    assert bent[0] > 0.5
    _, near = f.blend(pose, np.array([0.0]), reach=np.array([0.03]))
    assert near[0] == 0.0
    # a reference 0.2 m on, past the orbit: the wall bends the way there as before
    _, far = f.blend(pose, np.array([0.0]), reach=np.array([0.2]))
    assert far[0] == pytest.approx(bent[0])
