"""The world's two physics paths (numpy for many robots, scalar Python for a few) are the same
equations: flown with the same random commands they must agree to the last bit."""

from __future__ import annotations

import numpy as np
import pytest

from hw_mock import world as world_mod
from hw_mock.world import MotorModel, RobotBody, World, WorldParams


def _fleet(n: int, physics: str, params: WorldParams, obstacles: bool) -> World:
    bodies = [RobotBody(f"r{i}", radius_m=0.09 + 0.01 * (i % 3),
                        motor_direction=-1 if i % 2 else 1) for i in range(n)]
    # Close together, so robots touch each other and the walls and obstacles.
    start = np.array([[1.0 + 0.17 * (i % 4), 1.0 + 0.2 * (i // 4), 0.7 * i] for i in range(n)])
    w = World(bodies, start, params, seed=5, t0=1234.5678, physics=physics)
    if obstacles:
        w.set_obstacles(np.array([[1.3, 1.45, 0.12], [0.6, 0.7, 0.05]]),
                        np.array([[0.0, 0.0, 0.85, 3.0], [1.9, 0.0, 2.0, 3.0]]))
    return w


def _fly(w: World, ticks: int, seed: int) -> list[tuple]:
    """Random powers, tacho limits, enable/disable and obstacles; a snapshot every tick."""
    rng = np.random.default_rng(seed)
    n, t, snaps = w.n, w.t, []
    for k in range(ticks):
        kind = rng.integers(0, 4)
        if kind == 0:
            w.set_powers(rng.uniform(-110, 110, (n, 2)))
        elif kind == 1:
            for _ in range(rng.integers(1, 4)):
                i, m = int(rng.integers(n)), int(rng.integers(2))
                p = float(rng.choice([0.0, -0.0, rng.uniform(-100, 100)]))
                limit = None if rng.random() < 0.3 else w.shaft_angle_deg(i, m) + rng.uniform(
                    -300, 300)
                w.set_motor_power(i, m, p, limit)
        elif kind == 2:
            w.set_enabled(int(rng.integers(n)), bool(rng.random() < 0.6))
        elif k % 50 == 3:
            w.set_obstacles(np.vstack([w.obstacles, [*rng.uniform(0.5, 2.0, 2), 0.08]]), w.walls)
        # Uneven ticks, some shorter than a substep, so substeps straddle tick edges.
        t += float(rng.choice([1 / 30, 0.0004, 0.0125, 0.1]))
        w.advance_to(t)
        v, om = w.velocities()
        snaps.append((w.pose.copy(), w.shaft_deg.copy(), w.shaft_dps.copy(), w.power.copy(),
                      w.stop_at_deg.copy(), w.stopped_by_limit.copy(), v, om,
                      w._hist_t.copy(), w._hist_pose.copy(), w._hist_i, w._in_contact.copy(),
                      w._in_obstacle.copy(), w.collisions, w.obstacle_collisions,
                      w.min_pair_distance, w.min_obstacle_clearance, w.t, w._substeps,
                      w._next_contact_check, w.pose_at(t - 0.5)))
    return snaps


def _assert_same(a: list[tuple], b: list[tuple]) -> None:
    for k, (sa, sb) in enumerate(zip(a, b, strict=True)):
        for j, (x, y) in enumerate(zip(sa, sb, strict=True)):
            xa, ya = np.asarray(x), np.asarray(y)
            # Bit for bit: equal values, the same dtype and the same bytes (signed zeros too).
            same = (xa.dtype == ya.dtype and np.array_equal(xa, ya, equal_nan=xa.dtype.kind == "f")
                    and xa.tobytes() == ya.tobytes())
            assert same, f"tick {k}, item {j}: numpy {x!r} != scalar {y!r}"


@pytest.mark.parametrize(("n", "params", "obstacles"), [
    (4, WorldParams(motor=MotorModel()), True),
    (4, WorldParams(motor=MotorModel()), False),
    (1, WorldParams(), True),
    (7, WorldParams(slip_fraction=0.2, contact_check_s=0.003, history_s=0.25), True),
    (3, WorldParams(substep_s=0.0025, motor=MotorModel(deadband_power=0.0, deadband_spread=0.0)),
     True),
])
def test_scalar_and_numpy_paths_are_bit_identical(n: int, params: WorldParams,
                                                  obstacles: bool) -> None:
    a = _fly(_fleet(n, "numpy", params, obstacles), 300, seed=n)
    b = _fly(_fleet(n, "scalar", params, obstacles), 300, seed=n)
    _assert_same(a, b)
    last = a[-1]
    # The flight did exercise what it should: contacts, stops by tacho limit, a history.
    assert last[13] > 0 or n == 1
    assert not obstacles or n == 1 or last[14] > 0
    assert any(s[5].any() for s in a)


def test_auto_picks_the_scalar_path_for_few_robots_without_noise() -> None:
    few = _fleet(4, "auto", WorldParams(), False)
    assert few._use_scalar() == world_mod._SCALAR_MATH_MATCHES_NUMPY
    many = _fleet(world_mod.SCALAR_MAX_ROBOTS + 1, "auto", WorldParams(), False)
    assert not many._use_scalar()
    for physics in ("auto", "scalar"):  # speed noise draws per substep: numpy only
        assert not _fleet(4, physics, WorldParams(speed_noise=0.01), False)._use_scalar()


def test_math_sin_cos_match_numpy_here() -> None:
    # If this fails the scalar path is switched off on this machine ("auto" picks numpy).
    assert world_mod._SCALAR_MATH_MATCHES_NUMPY
