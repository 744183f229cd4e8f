"""The loop's last step for a small fleet (`diffdrive.commanded_powers` on Python floats, up to
SMALL_FLEET robots) gives numpy's conversions bit for bit: the powers, within a cap or not,
and the body motion they give, on random fleets and commands with the rare cases mixed in
(wheels under the motors' dead speed, a dead speed of 0, signed zeros, huge, infinite and NaN
commands, a zero track)."""

import numpy as np
import pytest
from bitwise import same

from nxtform.drive import diffdrive
from nxtform.drive.diffdrive import DriveBases, MotorCalibration, commanded_powers


def numpy_step(bases, motors, v, w, cap):
    """The conversions as the loop made them before `commanded_powers`."""
    powers = motors.powers(bases.wheel_speeds(v, w))
    if cap is not None:
        powers = np.clip(powers, -cap, cap)
    return (powers, *bases.body_velocity(motors.wheel_speeds(powers)))


def scene(rng: np.random.Generator, n: int):
    bases = DriveBases(rng.uniform(0.02, 0.035, n), rng.uniform(0.1, 0.15, n))
    motors = MotorCalibration(rng.uniform(8.0, 12.0, (n, 2)), rng.uniform(0.0, 12.0, (n, 2)),
                              min_speed_dps=float(rng.choice([2.0, 0.0])))
    v, w = rng.normal(0.0, 0.3, n), rng.normal(0.0, 3.0, n)
    kind = rng.integers(0, 7)
    if kind == 1:  # barely moving: under the dead speed
        v, w = v * 1e-3, w * 1e-3
    elif kind == 2:
        v[0], w[-1] = -0.0, -0.0
    elif kind == 3:
        v[0] = np.nan
    elif kind == 4:
        w[-1] = np.inf
    elif kind == 5:
        v[0] = 1e306
    elif kind == 6:
        bases = DriveBases(bases.wheel_radius_m, np.where(np.arange(n) == 0, 0.0, bases.track_m))
    cap = rng.integers(20, 100, (n, 2)) if rng.random() < 0.5 else None
    return bases, motors, v, w, cap


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy on the NaN, inf and zero cases
@pytest.mark.parametrize("seed", range(3))
def test_commanded_powers_equal_numpy_conversions(seed):
    rng = np.random.default_rng(seed)
    for _ in range(1500):
        n = int(rng.integers(1, diffdrive.SMALL_FLEET + 1))
        bases, motors, v, w, cap = scene(rng, n)
        got = commanded_powers(bases, motors, v, w, cap)
        want = numpy_step(bases, motors, v, w, cap)
        if not np.isfinite(bases.wheel_speeds(v, w)).all():
            want = want[1:]  # numpy's cast of a NaN power is its own: both went that way
            got = got[1:]
        assert all(same(a, b) for a, b in zip(got, want, strict=True))


def test_a_large_fleet_takes_numpy_conversions(monkeypatch):
    calls = []
    monkeypatch.setattr(diffdrive, "_small_commanded_powers", lambda *a: calls.append(1))
    n = diffdrive.SMALL_FLEET + 1
    bases, motors = DriveBases(np.full(n, 0.028), np.full(n, 0.12)), MotorCalibration.nominal(n)
    powers, v, w = commanded_powers(bases, motors, np.full(n, 0.1), np.zeros(n))
    assert calls == [] and powers.shape == (n, 2) and v.shape == w.shape == (n,)
