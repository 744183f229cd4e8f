"""Differential drive: body (v, w) <-> wheel speeds <-> NXT motor power, for a whole fleet.

`DriveBase` is one robot's geometry (wheel radius, axle track), as a Pybricks DriveBase is;
`DriveBases` holds the fleet's as arrays so the loop converts every robot at once.
`MotorCalibration` maps wheel speed to power through each motor's gain and deadband (what
`nxtform calibrate motors` measures), and back.

Saturation scales v and w together so that no wheel exceeds its limit: the commanded curvature
w / v is kept, where clipping each wheel on its own would bend the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from nxtform.config import ConfigError, FleetConfig, Section, read_yaml
from nxtform.geometry import Array
from nxtform.nominal import NOMINAL_MOTOR

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class DriveBase:
    """One robot's drive geometry: wheel radius and axle track (wheel centre to centre), m."""

    wheel_radius_m: float
    track_m: float

    def wheel_speeds(self, v: float, w: float) -> tuple[float, float]:
        """Left and right wheel angular speed (rad/s) for body speed v and turn rate w."""
        half = 0.5 * self.track_m * w
        return ((v - half) / self.wheel_radius_m, (v + half) / self.wheel_radius_m)

    def body_velocity(self, left: float, right: float) -> tuple[float, float]:
        """Body (v, w) for wheel angular speeds (rad/s)."""
        r = self.wheel_radius_m
        return (0.5 * r * (left + right), r * (right - left) / self.track_m)


@dataclass(frozen=True)
class DriveBases:
    """The fleet's drive bases as arrays `(N,)`, for vectorised conversion."""

    wheel_radius_m: Array
    track_m: Array

    @staticmethod
    def of(bases: list[DriveBase]) -> DriveBases:
        return DriveBases(
            np.array([b.wheel_radius_m for b in bases]), np.array([b.track_m for b in bases])
        )

    @staticmethod
    def from_fleet(fleet: FleetConfig) -> DriveBases:
        return DriveBases.of([DriveBase(r.wheel_radius_m, r.track_m) for r in fleet.robots])

    def wheel_speeds(self, v: Array, w: Array) -> Array:
        """`(N, 2)` left/right wheel angular speeds, rad/s.

        Written into one array in place (no np.stack): called twice a tick, where at a
        handful of robots each numpy call's fixed cost is the cost."""
        half = 0.5 * self.track_m * w
        out = np.empty((len(half), 2))
        np.subtract(v, half, out=out[:, LEFT])
        np.add(v, half, out=out[:, RIGHT])
        out /= self.wheel_radius_m[:, None]
        return out

    def body_velocity(self, wheels: Array) -> tuple[Array, Array]:
        r = self.wheel_radius_m
        return (
            0.5 * r * (wheels[:, LEFT] + wheels[:, RIGHT]),
            r * (wheels[:, RIGHT] - wheels[:, LEFT]) / self.track_m,
        )

    def saturate(
        self, v: Array, w: Array, wheel_max_rad_s: Array, v_max: float | None = None
    ) -> tuple[Array, Array, Array]:
        """Scale (v, w) of each robot by one factor so both wheels stay within their limit.

        Returns the scaled v, w and the factor (1 where nothing was limited).
        """
        # The larger wheel speed, |v| + |w| track / 2 over the radius, as the wheels' (no
        # (N, 2) array and no reduction over its rows: the same values, fewer numpy calls).
        half = 0.5 * self.track_m * w
        peak = np.maximum(np.abs((v - half) / self.wheel_radius_m),
                          np.abs((v + half) / self.wheel_radius_m))
        scale = np.minimum(1.0, wheel_max_rad_s / np.maximum(peak, 1e-12))
        if v_max is not None:
            scale = np.minimum(scale, v_max / np.maximum(np.abs(v), 1e-12))
        return v * scale, w * scale, scale


@dataclass(frozen=True)
class MotorCalibration:
    """Per-motor `(N, 2)` gain (deg/s per power unit above the deadband) and deadband (power).

    Power for a wheel speed: sgn(w) (deadband + |w| / gain), zero below `min_speed_dps`.
    """

    gain_dps_per_power: Array
    deadband_power: Array
    max_power: float = 100.0
    min_speed_dps: float = 2.0

    @staticmethod
    def nominal(n: int, gain: float = NOMINAL_MOTOR.gain_dps_per_power,
                deadband: float = NOMINAL_MOTOR.deadband_power) -> MotorCalibration:
        return MotorCalibration(np.full((n, 2), gain), np.full((n, 2), deadband))

    def max_wheel_speed_rad_s(self) -> Array:
        """`(N,)` the speed the slower wheel of each robot reaches at full power."""
        top = (self.max_power - self.deadband_power) * self.gain_dps_per_power
        return np.deg2rad(top.min(axis=1))

    def powers(self, wheels_rad_s: Array) -> Array:
        """Integer power `(N, 2)` in -100..100 for wheel speeds in rad/s (robot frame)."""
        dps = np.rad2deg(wheels_rad_s)
        mag = self.deadband_power + np.abs(dps) / self.gain_dps_per_power
        p = np.where(np.abs(dps) < self.min_speed_dps, 0.0, np.sign(dps) * mag)
        # min(max(...)), not np.clip: the same values at a third of the fixed cost.
        return np.minimum(np.maximum(np.rint(p), -self.max_power),
                          self.max_power).astype(np.int64)

    def wheel_speeds(self, powers: Array) -> Array:
        """The inverse: expected wheel speed in rad/s for integer powers."""
        p = np.asarray(powers, dtype=float)
        excess = np.maximum(np.abs(p) - self.deadband_power, 0.0)
        return np.deg2rad(np.sign(p) * excess * self.gain_dps_per_power)

    def save(self, path: str | Path, names: list[str]) -> None:
        data = {
            "motors": {
                name: {
                    "left": {"gain_dps_per_power": float(self.gain_dps_per_power[i, 0]),
                             "deadband_power": float(self.deadband_power[i, 0])},
                    "right": {"gain_dps_per_power": float(self.gain_dps_per_power[i, 1]),
                              "deadband_power": float(self.deadband_power[i, 1])},
                }
                for i, name in enumerate(names)
            }
        }
        Path(path).write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")

    @staticmethod
    def load_or_nominal(path: str | Path, names: list[str]
                        ) -> tuple[MotorCalibration, list[str]]:
        """The entries of `names` that the file has, the nominal motor for the others (a dry
        run's simulated robots beyond the fleet file's), and the names of those others."""
        return MotorCalibration._read(path, names, missing_ok=True)

    @staticmethod
    def load(path: str | Path, names: list[str]) -> MotorCalibration:
        """Read calibration/motors.yaml; a robot missing from it is an error naming it."""
        return MotorCalibration._read(path, names, missing_ok=False)[0]

    @staticmethod
    def _read(path: str | Path, names: list[str], missing_ok: bool
              ) -> tuple[MotorCalibration, list[str]]:
        if not names:
            raise ConfigError(f"{path}: no robots to read a calibration for")
        top = read_yaml(path)
        motors = top.section("motors")
        top.done()
        out = MotorCalibration.nominal(len(names))
        missing = []
        for i, name in enumerate(names):
            if not motors.has(name):
                if not missing_ok:
                    raise motors.fail(name, f"an entry for robot {name!r} (nxtform calibrate "
                                            "motors)")
                missing.append(name)
                continue
            robot = motors.section(name)
            for j, side in enumerate(("left", "right")):
                m: Section = robot.section(side)
                out.gain_dps_per_power[i, j] = m.number("gain_dps_per_power", min=0.0,
                                                        strict_min=True)
                out.deadband_power[i, j] = m.number("deadband_power", min=0.0, max=99.0)
                m.done()
            robot.done()
        motors.done_reading_all()  # entries for robots not in this run are allowed
        return out, missing


def commanded_powers(bases: DriveBases, motors: MotorCalibration, v: Array, w: Array,
                     cap: Array | None = None) -> tuple[Array, Array, Array]:
    """The loop's last step: the powers `(N, 2)` for body commands (v, w) `(N,)`, within `cap`
    `(N, 2)` when given, and the body motion (v, w) those powers give. For up to SMALL_FLEET
    robots on Python floats in one pass (the four conversions' numpy calls: 37 against 24 us
    at 4 robots on CPU time), with the same values (tests/drive/test_commanded_powers.py);
    numpy's conversions otherwise, or for a command that is not finite."""
    n = len(bases.track_m)
    if (n <= SMALL_FLEET and type(v) is np.ndarray and type(w) is np.ndarray
            and v.shape == w.shape == (n,) and motors.gain_dps_per_power.shape == (n, 2)):
        small = _small_commanded_powers(bases, motors, v.tolist(), w.tolist(),
                                        None if cap is None else cap.tolist())
        if small is not None:
            return small
    powers = motors.powers(bases.wheel_speeds(v, w))
    if cap is not None:  # rounding to a whole power may not pass the cap
        powers = np.clip(powers, -cap, cap)
    v_eff, w_eff = bases.body_velocity(motors.wheel_speeds(powers))
    return powers, v_eff, w_eff


# Up to this many robots `commanded_powers` runs on Python floats: its loop grows by some
# 4 us a robot, the numpy calls' cost hardly at all (CPU time: 24 against 36 us at 4 robots,
# 33 against 36 at 6, the two even at 7).
SMALL_FLEET = 6
_RAD2DEG = 180.0 / math.pi  # np.rad2deg multiplies by this constant
_DEG2RAD = math.pi / 180.0  # np.deg2rad likewise


def _small_commanded_powers(bases: DriveBases, motors: MotorCalibration, v: list[float],
                            w: list[float], cap: list[list[int]] | None
                            ) -> tuple[Array, Array, Array] | None:
    """`commanded_powers` robot by robot, each conversion in its numpy order of operations;
    None for a command or a power that is not finite (numpy's cast of a NaN power has no
    Python counterpart, and round() raises on one) or a zero divisor (numpy warns, Python
    raises)."""
    top, slow = motors.max_power, motors.min_speed_dps
    powers: list[int] = []
    vs: list[float] = []
    ws: list[float] = []
    caps = cap or [None] * len(v)
    try:
        for vi, wi, t, r, (gl, gr), (dl, dr), c in zip(
                v, w, bases.track_m.tolist(), bases.wheel_radius_m.tolist(),
                motors.gain_dps_per_power.tolist(), motors.deadband_power.tolist(), caps,
                strict=True):
            if not (math.isfinite(vi) and math.isfinite(wi)):
                return None
            half = 0.5 * t * wi
            ql = _power((vi - half) / r * _RAD2DEG, gl, dl, top, slow)
            qr = _power((vi + half) / r * _RAD2DEG, gr, dr, top, slow)
            if c is not None:
                ql, qr = min(max(ql, -c[0]), c[0]), min(max(qr, -c[1]), c[1])
            powers += (ql, qr)
            left, right = _wheel_speed(ql, gl, dl), _wheel_speed(qr, gr, dr)
            vs.append(0.5 * r * (left + right))  # bases.body_velocity
            ws.append(r * (right - left) / t)
    except (ZeroDivisionError, OverflowError, ValueError):  # an infinite or NaN power
        return None
    return (np.array(powers, dtype=np.int64).reshape(-1, 2), np.array(vs, dtype=float),
            np.array(ws, dtype=float))


def _power(dps: float, gain: float, dead: float, top: float, slow: float) -> int:
    """`MotorCalibration.powers` of one wheel speed in deg/s: sign(dps) (dead + |dps| / gain),
    0 under `slow`, rounded half to even (as rint) and held within `top`."""
    mag = dead + abs(dps) / gain
    p = 0.0 if abs(dps) < slow or dps == 0.0 else (-mag if dps < 0.0 else mag)
    return int(min(max(round(p), -top), top))


def _wheel_speed(power: int, gain: float, dead: float) -> float:
    """`MotorCalibration.wheel_speeds` of one whole power: sign(p) excess gain, in rad/s."""
    sign = 1.0 if power > 0 else (-1.0 if power < 0 else 0.0)
    return sign * max(abs(float(power)) - dead, 0.0) * gain * _DEG2RAD
