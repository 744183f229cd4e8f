"""The per-tick code's shortcuts for small teams give the values of the general numpy path, bit
for bit, on random inputs: the law on Python floats up to SMALL_TEAM robots, the rare cases'
numpy calls left out of a tick without them (the law, the field), the constant-motion slot
states, the predictor's walk back from its newest command, the saturation without the (N, 2)
wheel array, the look-ahead's free-space test a rectangle and a circle at a time."""

import math

import numpy as np
import pytest

from nxtform.control import vectorfield
from nxtform.control.formation import slot_states
from nxtform.control.predict import CommandPredictor
from nxtform.control.reference import TargetState
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases, MotorCalibration


def same(a, b) -> bool:
    """Equal bit for bit, the sign of a zero and NaN included."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind != "f":
        return bool(np.array_equal(a, b))
    return bool(np.array_equal(a, b, equal_nan=True)
                and np.array_equal(np.signbit(a), np.signbit(b)))


def random_scene(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses and references with every rare case mixed in: targets moving backwards,
    standing targets, robots on their reference, a robot on its target's centre of
    rotation."""
    tg = TargetState(*rng.uniform(-2.0, 2.0, 3), 0.15, float(rng.choice([0.0, 0.3, -0.4])))
    refs = slot_states(tg, rng.uniform(-1.0, 1.0, (n, 2)))
    kind = rng.integers(0, 5, n)
    refs[kind == 1, 3] *= -1.0  # backwards
    refs[kind == 2, 3] = 0.0  # standing
    poses = refs[:, :3] + rng.normal(0.0, 0.2, (n, 3))
    poses[kind == 3, :2] = refs[kind == 3, :2]  # on the reference
    centre = np.nonzero((kind == 4) & (refs[:, 4] != 0.0))[0]
    for i in centre:  # on the centre of rotation
        r = refs[i, 3] / refs[i, 4]
        poses[i, :2] = refs[i, 0] - r * math.sin(refs[i, 2]), refs[i, 1] + r * math.cos(refs[i, 2])
    return poses, refs


LAWS = [dict(speed_law=law, reverse_allowed=rev, integral=integral)
        for law in ("arc", "seed") for rev in (False, True) for integral in (True, False)]


def assert_same_output(one, out, rows=slice(None)) -> None:
    for name in ("v", "w", "e_l", "e_theta", "e_y", "standing", "v_aligned"):
        assert same(getattr(one, name), getattr(out, name)[rows]), name


@pytest.mark.parametrize("params", LAWS)
def test_small_team_law_equals_the_numpy_law(params, monkeypatch):
    """`_small_team_law` (Python floats, up to SMALL_TEAM robots) gives the numpy law's
    commands and integrator states bit for bit, over ticks, every rare case mixed in."""
    import nxtform.control.tracking as tracking

    rng = np.random.default_rng(6)
    for _ in range(25):
        n = int(rng.integers(1, tracking.SMALL_TEAM + 1))
        poses, refs = random_scene(rng, n)
        small, big = VectorFieldController(**params), VectorFieldController(**params)
        for step in range(20):
            dt = (None if step == 0 else 0.03 if step % 3 == 0
                  else np.where(rng.uniform(size=n) < 0.2, 0.0, 0.04))
            out_small = small.compute(poses, refs, dt=dt)
            monkeypatch.setattr(tracking, "SMALL_TEAM", 0)
            out_big = big.compute(poses, refs, dt=dt)
            monkeypatch.undo()
            assert_same_output(out_small, out_big)
            for state in ("u_w", "u_v", "dwell"):
                assert same(getattr(small, state), getattr(big, state)), state
            poses = poses + rng.normal(0.0, 0.01, (n, 3))


@pytest.mark.parametrize("speed_law", ["arc", "seed"])
@pytest.mark.parametrize("reverse_allowed", [False, True])
def test_law_for_a_team_equals_the_law_for_each_robot_alone(speed_law, reverse_allowed,
                                                           monkeypatch):
    """The numpy law: the team's tick takes the general path (its rare cases mixed in); each
    robot alone takes the shortcuts its own case allows. Over ticks, so that the
    integrators' state is compared too."""
    import nxtform.control.tracking as tracking

    monkeypatch.setattr(tracking, "SMALL_TEAM", 0)
    rng = np.random.default_rng(7)
    for _ in range(25):
        n = int(rng.integers(2, 9))
        poses, refs = random_scene(rng, n)
        team = VectorFieldController(speed_law=speed_law, reverse_allowed=reverse_allowed)
        alone = [VectorFieldController(speed_law=speed_law, reverse_allowed=reverse_allowed)
                 for _ in range(n)]
        for step in range(20):
            dt = None if step == 0 else np.where(rng.uniform(size=n) < 0.2, 0.0, 0.04)
            out = team.compute(poses, refs, dt=dt)
            for i, law in enumerate(alone):
                one = law.compute(poses[i:i + 1], refs[i:i + 1],
                                  dt=None if dt is None else dt[i:i + 1])
                assert_same_output(one, out, slice(i, i + 1))
                assert same(law.u_w, team.u_w[i:i + 1]) and same(law.u_v, team.u_v[i:i + 1])
                assert same(law.dwell, team.dwell[i:i + 1])
            poses = poses + rng.normal(0.0, 0.01, (n, 3))


def test_field_for_followers_off_the_centre_equals_the_general_path():
    rng = np.random.default_rng(8)
    for _ in range(300):
        n = int(rng.integers(2, 9))
        dx, dy, th = rng.normal(0.0, 1.0, (3, n))
        kappa = rng.choice([0.0, 1.5, -2.0], n)
        at = (rng.uniform(size=n) < 0.3) & (kappa != 0.0)
        dx[at], dy[at] = 0.0, 1.0 / kappa[at]  # on the centre
        team = vectorfield.field(dx, dy, th, kappa, 4.0)
        for i in range(n):
            one = vectorfield.field(dx[i:i + 1], dy[i:i + 1], th[i:i + 1], kappa[i:i + 1], 4.0)
            for name in ("theta_d", "e_y", "dtheta_ddx", "dtheta_ddy", "at_centre", "tau",
                         "radius_ratio"):
                assert same(getattr(one, name), getattr(team, name)[i:i + 1]), name


def general_slot_states(target: TargetState, slots: np.ndarray) -> np.ndarray:
    """slot_states as one general numpy expression (the rate of the heading always)."""
    a, lat = slots[:, 0], slots[:, 1]
    c, s = math.cos(target.theta), math.sin(target.theta)
    out = np.empty((len(slots), 5))
    out[:, 0] = target.x + c * a - s * lat
    out[:, 1] = target.y + s * a + c * lat
    u = target.v - target.w * lat
    q = target.w * a
    speed2 = u * u + q * q
    moving = speed2 > 1e-12
    psi = np.where(moving, np.arctan2(q, u), 0.0)
    du = target.dv - target.dw * lat
    dq = target.dw * a
    dpsi = np.where(moving, (dq * u - q * du) / np.where(moving, speed2, 1.0), 0.0)
    out[:, 2] = np.mod(target.theta + psi + np.pi, 2 * np.pi) - np.pi
    out[:, 3] = np.sqrt(speed2)
    out[:, 4] = target.w + dpsi
    return out


def test_slot_states_equal_the_general_expression():
    rng = np.random.default_rng(9)
    pick = [0.0, -0.0, 0.12, -0.12, 1e-7, 0.3]
    for i in range(1500):
        n = int(rng.integers(0, 13))  # the Python-float path up to SMALL_TEAM, numpy beyond
        v, w, dv, dw = (float(rng.choice(pick)) for _ in range(4))
        target = TargetState(*rng.uniform(-4.0, 4.0, 3), v, w, dv * (i % 3 == 0),
                             dw * (i % 4 == 0))
        slots = (rng.choice([0.0, -0.0, 0.3, -0.3, 1e-8], (n, 2)) if i % 2
                 else rng.uniform(-1.0, 1.0, (n, 2)))
        assert same(slot_states(target, slots), general_slot_states(target, slots))


def test_predictor_walk_back_equals_the_sorted_history():
    """Commands recorded in time order (the loop's): the walk from the newest gives what
    sorting the whole history gives, across the ring's wrap and before it is full."""
    rng = np.random.default_rng(10)
    for _ in range(300):
        n = int(rng.integers(1, 6))
        p = CommandPredictor(n, history=int(rng.integers(2, 12)))
        t = float(rng.uniform(-1.0, 1.0))
        for _ in range(int(rng.integers(0, 30))):
            t += float(rng.uniform(0.001, 0.05))
            p.record(t, rng.normal(0.0, 0.2, n), rng.normal(0.0, 1.0, n))
        poses = rng.normal(0.0, 1.0, (n, 3))
        for _ in range(10):
            a = t + float(rng.uniform(-0.6, 0.1))
            b = a + float(rng.uniform(-0.05, 0.3))
            assert same(p.predict(poses, a, b), p._predict_sorted(poses, a, b))


def test_predictor_out_of_order_records_still_sort():
    p = CommandPredictor(1, history=4)
    p.record(1.0, np.array([0.1]), np.array([0.0]))
    p.record(0.5, np.array([0.2]), np.array([0.0]))  # out of order: the history is sorted
    out = p.predict(np.zeros((1, 3)), 0.5, 1.5)
    assert out[0, 0] == pytest.approx(0.2 * 0.5 + 0.1 * 0.5)


def test_saturation_equals_the_wheel_array_definition():
    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(1, 9))
        bases = DriveBases(rng.uniform(0.02, 0.03, n), rng.uniform(0.1, 0.14, n))
        motors = MotorCalibration(rng.uniform(8.0, 12.0, (n, 2)), rng.uniform(5.0, 10.0, (n, 2)))
        v, w = rng.normal(0.0, 0.5, n), rng.normal(0.0, 5.0, n)
        wm = motors.max_wheel_speed_rad_s()
        half = 0.5 * bases.track_m * w
        wheels = np.stack([v - half, v + half], axis=1) / bases.wheel_radius_m[:, None]
        assert same(bases.wheel_speeds(v, w), wheels)
        scale = np.minimum(1.0, wm / np.maximum(np.abs(wheels).max(axis=1), 1e-12))
        scale = np.minimum(scale, 0.35 / np.maximum(np.abs(v), 1e-12))
        sv, sw, ss = bases.saturate(v, w, wm, 0.35)
        assert same(ss, scale) and same(sv, v * scale) and same(sw, w * scale)
        p = np.where(np.abs(np.rad2deg(wheels)) < motors.min_speed_dps, 0.0,
                     np.sign(wheels) * (motors.deadband_power
                                        + np.abs(np.rad2deg(wheels)) / motors.gain_dps_per_power))
        expect = np.clip(np.rint(p), -motors.max_power, motors.max_power).astype(np.int64)
        assert same(motors.powers(wheels), expect)


def broadcast_hard(space, pts: np.ndarray) -> np.ndarray:
    """The bounds' and rectangles' intrusion as one (points x rectangles) broadcast."""
    x, y = pts[..., 0], pts[..., 1]
    b, q = space.bounds, space.q
    out = np.maximum(np.maximum(b[0] + q - x, x - (b[2] - q)),
                     np.maximum(b[1] + q - y, y - (b[3] - q)))
    if len(space.rects):
        r = space.rects
        dx = np.maximum(r[:, 0] - x[..., None], x[..., None] - r[:, 2])
        dy = np.maximum(r[:, 1] - y[..., None], y[..., None] - r[:, 3])
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        signed = outside + np.minimum(np.maximum(dx, dy), 0.0)
        out = np.maximum(out, (q - signed).max(axis=-1))
    return out


def narrows_plainly(space, team: np.ndarray, half_width: float) -> bool:
    """`FreeSpace.in_narrows` as the exterior distance to each rectangle against the reach."""
    if len(space.rects) == 0:
        return False
    r = space.rects
    x, y = team[:, None, 0], team[:, None, 1]
    dx = np.maximum(r[:, 0] - x, x - r[:, 2])
    dy = np.maximum(r[:, 1] - y, y - r[:, 3])
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return bool(np.any(outside < space.q + half_width))


def broadcast_circles(space, pts, circles, normals) -> np.ndarray:
    """The circles' intrusion as one (points x circles) broadcast."""
    if len(circles) == 0:
        return np.full(pts.shape[:-1], -math.inf)
    reach = circles[:, 2] + space.q
    side = normals[:, None, :] * reach[None, :, None]
    centre = circles[None, :, :2]
    beside = np.stack([centre + side, centre - side])
    clear = broadcast_hard(space, beside) <= 0.0
    if len(circles) > 1:
        d = np.linalg.norm(beside[..., None, :] - circles[None, None, None, :, :2], axis=-1)
        own = np.eye(len(circles), dtype=bool)[None, None]
        clear &= np.all((d >= circles[:, 2] + space.q) | own, axis=-1)
    blocking = ~clear.any(axis=0)
    d = np.linalg.norm(pts[..., None, :] - circles[:, :2], axis=-1)
    return np.where(blocking[None, :, None, :], reach - d, -math.inf).max(axis=-1)


def test_free_space_test_equals_the_broadcast():
    """The look-ahead's rectangle tests (at a time, and in one broadcast for few points) give
    the broadcast's values, on random arenas (walls, a corridor, posts) and points inside,
    outside and on the walls' corners."""
    from nxtform.config import ArenaConfig, CircleObstacle, RectObstacle
    from nxtform.control.freespace import FreeSpace

    rng = np.random.default_rng(12)
    for i in range(60):
        walls = tuple(RectObstacle(x, y, x + w, y + h) for x, y, w, h in
                      rng.uniform([0.0, 0.0, 0.1, 0.1], [3.5, 2.5, 1.0, 1.0],
                                  (int(rng.integers(0, 5)), 4)))
        posts = tuple(CircleObstacle(*p) for p in
                      rng.uniform([0.3, 0.3, 0.05], [3.7, 2.7, 0.2], (int(rng.integers(0, 4)), 3)))
        corridors = (RectObstacle(2.4, 1.2, 2.8, 1.8),) if i % 2 else ()
        space = FreeSpace(ArenaConfig(0.0, 0.0, 4.0, 3.0, posts, walls, corridors=corridors),
                          0.09)
        # Many points (a rectangle at a time) and few (one broadcast over the rectangles),
        # the few (7 instants) kept for the circles below.
        for shape in ((4, 41, 5, 2), (3, 7, 5, 2)):
            pts = rng.uniform(-0.5, 4.5, shape)
            if len(space.rects):  # exactly on corners and edges too
                pts[0, 0, :4] = np.column_stack([space.rects[0][[0, 2, 0, 2]],
                                                 space.rects[0][[1, 3, 3, 1]]])
            assert same(space.hard_intrusion(pts), broadcast_hard(space, pts))
            # The narrows test, a team at a time: any robot within its reach of a rectangle
            # (distance outside it, 0 inside), against the plain exterior distance.
            for team in pts.reshape(-1, 5, 2)[:12]:
                for half_width in (0.0, 0.15, 0.6):
                    assert space.in_narrows(team, half_width) == narrows_plainly(
                        space, team, half_width)
        theta = rng.uniform(-math.pi, math.pi, 7)
        normals = np.column_stack([-np.sin(theta), np.cos(theta)])
        circles = space.circles
        if i % 3 == 0:
            circles = np.vstack([circles, [[2.0, 1.5, 0.09]]])
        assert same(space.circle_intrusion(pts, circles, normals),
                    broadcast_circles(space, pts, circles, normals))
