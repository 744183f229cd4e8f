"""`integrate_unicycle`'s small path (Python floats, up to SMALL_POSES poses, where math's sin
and cos give numpy's bits) gives the numpy path's poses bit for bit, on random poses and
commands with the rare cases mixed in: no turn, a turn under the straight-line limit, a
signed zero, a NaN pose, an infinite speed, no time."""

import numpy as np
import pytest

from nxtform import geometry


def same(a, b) -> bool:
    """Equal bit for bit, the sign of a zero and NaN included."""
    return bool(np.array_equal(a, b, equal_nan=True)
                and np.array_equal(np.signbit(a), np.signbit(b)))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's inf * 0 in the rare cases
@pytest.mark.parametrize("seed", range(3))
def test_small_unicycle_equals_the_numpy_step(seed, monkeypatch):
    if not geometry._SCALAR_TRIG_MATCHES_NUMPY:
        pytest.skip("math's sin and cos are not numpy's here: the small path is off")
    rng = np.random.default_rng(seed)
    for _ in range(2000):
        n = int(rng.integers(1, geometry.SMALL_POSES + 1))
        pose = rng.uniform(-5.0, 5.0, (n, 3))
        v, w = rng.normal(0.0, 0.2, n), rng.normal(0.0, 1.0, n)
        kind = rng.integers(0, 4)
        if kind == 1:
            w[:] = 0.0
        elif kind == 2:
            w[0], w[-1] = 1e-12, -0.0
        elif kind == 3:
            pose[0, 0], v[-1] = np.nan, np.inf
        dt = float(rng.choice([0.0, 1 / 30, 0.05, 1e-3]))
        small = geometry._small_unicycle(pose, v, w, dt)
        with monkeypatch.context() as m:
            m.setattr(geometry, "_SCALAR_TRIG_MATCHES_NUMPY", False)
            assert same(small, geometry.integrate_unicycle(pose, v, w, dt))
        assert same(small, geometry.integrate_unicycle(pose, v, w, dt))  # the path taken


def test_a_large_team_one_pose_or_a_dt_per_pose_take_the_numpy_step(monkeypatch):
    calls = []
    monkeypatch.setattr(geometry, "_small_unicycle", lambda *a: calls.append(1))
    big = np.zeros((geometry.SMALL_POSES + 1, 3))
    geometry.integrate_unicycle(big, np.ones(len(big)), np.ones(len(big)), 0.1)
    geometry.integrate_unicycle(np.zeros(3), 1.0, 1.0, 0.1)  # one pose (3,)
    few = np.zeros((3, 3))  # one dt per pose (the camera's smear)
    out = geometry.integrate_unicycle(few, np.ones(3), np.ones(3), np.array([0.0, 0.1, 0.2]))
    assert calls == [] and out.shape == (3, 3)
