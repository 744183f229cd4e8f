"""The physical world of the dry run: differential-drive robots moved by NXT motor power.

Each robot has two motors (left, right) on NXT ports. A motor turns power (-100..100) into
shaft speed through a deadband, a gain (deg/s per power unit) and a first-order lag; the shaft
turns the wheel (`direction` -1 for a motor mounted backwards), the wheels move the robot as a
unicycle, integrated exactly over fixed substeps (1 ms by default). Per-robot spread of gain,
deadband and lag is drawn from a seeded generator, so the same seed gives the same world: these
are the "hidden" parameters that motor calibration must recover.

The world is advanced lazily: `advance_to(t)` integrates up to time t with the powers in force.
All public methods take the world's lock, so bricks on their own threads can set powers while
the camera reads poses. Shaft angles are in degrees as the NXT encoder counts them.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nxtform.geometry import Array, integrate_unicycle, surface_clearance
from nxtform.nominal import NOMINAL_MOTOR

LEFT, RIGHT = 0, 1
PORTS = ("A", "B", "C")
# Up to this many robots the physics runs as a scalar Python loop, above it in numpy: the
# crossover measured by tools/bench_world.py (CPU ms per 33-substep tick, scalar vs numpy:
# 4 robots 0.31 vs 1.92, 16: 1.26 vs 2.07, 24: 2.06 vs 2.23, 32: 2.87 vs 2.36).
SCALAR_MAX_ROBOTS = 24


@dataclass(frozen=True)
class MotorModel:
    """Nominal NXT motor: about 170 rpm unloaded at 9 V, linear in power above a deadband."""

    gain_dps_per_power: float = NOMINAL_MOTOR.gain_dps_per_power
    deadband_power: float = NOMINAL_MOTOR.deadband_power
    lag_s: float = NOMINAL_MOTOR.lag_s
    max_power: float = 100.0
    # Per-robot, per-motor spread (standard deviation, as a fraction for gain and lag, in power
    # units for the deadband).
    gain_spread: float = 0.05
    deadband_spread: float = 1.5
    lag_spread: float = 0.1


@dataclass(frozen=True)
class RobotBody:
    """What the world needs to know of one robot: its wheels, ports and footprint."""

    name: str
    wheel_radius_m: float = 0.028
    track_m: float = 0.12
    radius_m: float = 0.09
    left_port: str = "B"
    right_port: str = "C"
    motor_direction: int = 1
    # Wiring as built, when it differs from what the fleet file says (`hw_mock.wiring`): each
    # motor's mounting (-1: turned around, its wheel runs backwards) and ports with no motor.
    mounting: tuple[int, int] = (1, 1)
    unplugged: tuple[str, ...] = ()


@dataclass(frozen=True)
class WorldParams:
    motor: MotorModel = field(default_factory=MotorModel)
    substep_s: float = 0.001
    # Wheel slip: a fraction of wheel speed lost on the ground (drawn per robot, per wheel).
    slip_fraction: float = 0.0
    # Multiplicative noise on wheel ground speed, standard deviation per substep.
    speed_noise: float = 0.0
    # How much pose history to keep, for delayed pose reads.
    history_s: float = 2.0
    # How often robot-robot contact is checked (collisions are counted on new contacts).
    contact_check_s: float = 0.005


@dataclass(frozen=True)
class HiddenMotorParams:
    """The drawn per-motor parameters `(N, 2)`: what calibration should find."""

    gain_dps_per_power: Array
    deadband_power: Array
    lag_s: Array
    slip_fraction: Array


class World:
    """N differential-drive robots on a floor, moved by motor power; seeded and deterministic."""

    def __init__(
        self,
        bodies: list[RobotBody],
        start_poses: Array,
        params: WorldParams | None = None,
        seed: int = 0,
        t0: float = 0.0,
        physics: str = "auto",
    ) -> None:
        self.params = params or WorldParams()
        # "auto": scalar for up to SCALAR_MAX_ROBOTS robots, else numpy; "scalar" / "numpy"
        # force one path (the two are bit-identical; tests compare them). Speed noise always
        # takes the numpy path (it draws from the generator every substep).
        self.physics = physics
        self.bodies = list(bodies)
        n = len(self.bodies)
        start = np.asarray(start_poses, dtype=float).reshape(n, 3)
        self.lock = threading.RLock()
        self.rng = np.random.default_rng(seed)
        m = self.params.motor
        self.hidden = HiddenMotorParams(
            gain_dps_per_power=m.gain_dps_per_power
            * (1.0 + m.gain_spread * self.rng.standard_normal((n, 2))),
            deadband_power=np.clip(
                m.deadband_power + m.deadband_spread * self.rng.standard_normal((n, 2)), 0.0, 40.0
            ),
            lag_s=np.clip(m.lag_s * (1.0 + m.lag_spread * self.rng.standard_normal((n, 2))),
                          1e-3, None),
            slip_fraction=np.clip(
                self.params.slip_fraction * (1.0 + 0.3 * self.rng.standard_normal((n, 2))),
                0.0, 0.9,
            ),
        )
        self.wheel_radius = np.array([b.wheel_radius_m for b in self.bodies])
        self.track = np.array([b.track_m for b in self.bodies])
        self.radius = np.array([b.radius_m for b in self.bodies])
        self.direction = np.array([b.motor_direction for b in self.bodies], dtype=float)
        # How each shaft turns its wheel: the robot's motor_direction times the motor's mounting.
        self.wheel_sign = self.direction[:, None] * np.array(
            [b.mounting for b in self.bodies], dtype=float).reshape(n, 2)
        self._port_to_motor = [
            {p: m for p, m in ((b.left_port, LEFT), (b.right_port, RIGHT))
             if p not in b.unplugged} for b in self.bodies
        ]
        self.t = float(t0)
        # Time is t0 + substeps * substep_s, not a running sum: a sum drifts by an ulp a substep
        # when t0 is large (a world started at a long uptime).
        self._t0 = float(t0)
        self._substeps = 0
        self.pose = start.copy()
        self.power = np.zeros((n, 2))  # applied power per motor
        self.shaft_dps = np.zeros((n, 2))  # shaft speed, deg/s (motor frame)
        self.shaft_deg = np.zeros((n, 2))  # encoder angle, deg (motor frame)
        self.stop_at_deg = np.full((n, 2), np.nan)  # a tacho target that coasts the motor
        self.stopped_by_limit = np.zeros((n, 2), dtype=bool)
        self.enabled = np.ones(n, dtype=bool)  # False: the robot is switched off (brick off)
        # Obstacles for contact counting (circles x, y, r); walls as rectangles.
        self.obstacles = np.zeros((0, 3))
        self.walls = np.zeros((0, 4))
        self.collisions = 0
        self.obstacle_collisions = 0
        self.min_pair_distance = np.inf
        self.min_obstacle_clearance = np.inf
        self._in_contact = np.zeros((n, n), dtype=bool)
        self._in_obstacle = np.zeros(n, dtype=bool)
        self._next_contact_check = self.t
        hist = max(2, round(self.params.history_s / self.params.substep_s))
        self._hist_t = np.full(hist, -np.inf)
        self._hist_pose = np.zeros((hist, n, 3))
        self._hist_i = 0
        self._record()
        self._scalar_dt: float | None = None  # `_scalar_constants`, made on first use
        self._scalar_lists: tuple[list[Any], ...] = ()

    @property
    def n(self) -> int:
        return len(self.bodies)

    # ------------------------------------------------------------------------ commanding

    def motor_index(self, robot: int, port: str) -> int | None:
        """LEFT or RIGHT for the motor wired to `port` of that robot's brick, None if no motor."""
        return self._port_to_motor[robot].get(port)

    def set_motor_power(
        self, robot: int, motor: int, power: float, stop_at_deg: float | None = None
    ) -> None:
        """Apply power to one motor from now on; with `stop_at_deg` it coasts once it gets there."""
        with self.lock:
            p = float(np.clip(power, -self.params.motor.max_power, self.params.motor.max_power))
            self.power[robot, motor] = p
            self.stop_at_deg[robot, motor] = np.nan if stop_at_deg is None else stop_at_deg
            self.stopped_by_limit[robot, motor] = False

    def set_powers(self, powers: Array) -> None:
        """Apply `(N, 2)` left/right powers to every robot at once, with no tacho limit."""
        with self.lock:
            m = self.params.motor.max_power
            self.power[:] = np.clip(powers, -m, m)
            self.stop_at_deg[:] = np.nan
            self.stopped_by_limit[:] = False

    def set_enabled(self, robot: int, enabled: bool) -> None:
        """Switch a robot's brick on or off: off, its motors get no power."""
        with self.lock:
            self.enabled[robot] = enabled
            if not enabled:
                self.power[robot] = 0.0
                self.stop_at_deg[robot] = np.nan

    def set_obstacles(self, circles: Array, walls: Array | None = None) -> None:
        with self.lock:
            self.obstacles = np.asarray(circles, dtype=float).reshape(-1, 3)
            self.walls = np.zeros((0, 4)) if walls is None else np.asarray(walls).reshape(-1, 4)

    # ------------------------------------------------------------------------ reading

    def poses(self) -> Array:
        with self.lock:
            return self.pose.copy()

    def pose_at(self, t: float) -> Array:
        """Poses at a past time t (the newest recorded sample not after t)."""
        with self.lock:
            valid = self._hist_t <= t + 1e-12
            if not valid.any():
                return self._hist_pose[np.argmin(self._hist_t)].copy()
            idx = np.argmax(np.where(valid, self._hist_t, -np.inf))
            return self._hist_pose[idx].copy()

    def velocities(self) -> tuple[Array, Array]:
        """Body speed v (m/s) and turn rate w (rad/s) of every robot now."""
        with self.lock:
            return self._body_velocity()

    def shaft_angle_deg(self, robot: int, motor: int) -> float:
        with self.lock:
            return float(self.shaft_deg[robot, motor])

    # ------------------------------------------------------------------------ physics

    def _body_velocity(self, noise: Array | None = None) -> tuple[Array, Array]:
        wheel_rad_s = np.deg2rad(self.shaft_dps) * self.wheel_sign
        ground = wheel_rad_s * self.wheel_radius[:, None] * (1.0 - self.hidden.slip_fraction)
        if noise is not None:
            ground = ground * noise
        v = 0.5 * (ground[:, LEFT] + ground[:, RIGHT])
        w = (ground[:, RIGHT] - ground[:, LEFT]) / self.track
        return v, w

    def advance_to(self, t: float) -> None:
        """Integrate from the world's time up to t (whole substeps) with the powers in force."""
        with self.lock:
            dt = self.params.substep_s
            steps = int(np.floor((t - self.t) / dt + 1e-9))
            if steps <= 0:
                return
            if self._use_scalar():
                self._advance_scalar(steps, dt)
            else:
                for _ in range(steps):
                    self._substep(dt)

    def _use_scalar(self) -> bool:
        """The scalar path for a handful of robots (numpy's fixed cost dominates there); numpy
        for many robots and whenever speed noise draws from the generator every substep."""
        if self.params.speed_noise > 0.0:  # the scalar path has no noise: always numpy
            return False
        if self.physics != "auto":
            return self.physics == "scalar"
        return self.n <= SCALAR_MAX_ROBOTS and _SCALAR_MATH_MATCHES_NUMPY

    # ---------------------------------------------------------------- physics, two paths
    #
    # The same substep written twice: `_substep` (numpy, all robots at once) and
    # `_advance_scalar` (plain Python floats, robot by robot). They MUST stay bit-identical:
    # the same float64 operations in the same order, numbered (1)-(8) in both. Change one, change
    # the other; tests/world/test_physics_paths.py flies both and compares every bit.
    # (math.sin/cos equal numpy's here, checked at import; np.exp does not equal math.exp, so
    # the lag decay is computed with np.exp in both.)

    def _substep(self, dt: float) -> None:
        h = self.hidden
        p = self.power * self.enabled[:, None]  # (1) power of a switched-off brick is 0
        excess = np.maximum(np.abs(p) - h.deadband_power, 0.0)  # (2) deadband
        target = np.sign(p) * excess * h.gain_dps_per_power
        decay = np.exp(-dt / h.lag_s)
        old = self.shaft_dps
        new = target + (old - target) * decay  # (3) first-order lag
        # Exact integral of the first-order response over the substep.
        moved = target * dt + (old - target) * h.lag_s * (1.0 - decay)
        self.shaft_dps = new
        self.shaft_deg = self.shaft_deg + moved
        self._apply_tacho_limits()  # (4)
        noise = None
        if self.params.speed_noise > 0.0:
            noise = 1.0 + self.params.speed_noise * self.rng.standard_normal(self.power.shape)
        v, w = self._body_velocity(noise)  # (5)
        self.pose = integrate_unicycle(self.pose, v, w, dt)  # (6)
        self._substeps += 1
        self.t = self._t0 + self._substeps * dt
        self._record()  # (7)
        if self.t >= self._next_contact_check - 1e-12:
            self._check_contacts()  # (8)
            self._next_contact_check = self.t + self.params.contact_check_s

    def _apply_tacho_limits(self) -> None:
        active = ~np.isnan(self.stop_at_deg)
        if not active.any():
            return
        forward = self.power >= 0
        reached = active & np.where(
            forward, self.shaft_deg >= self.stop_at_deg, self.shaft_deg <= self.stop_at_deg
        )
        if reached.any():
            # The firmware sets run state and regulation idle: the motor coasts from here.
            self.power[reached] = 0.0
            self.stop_at_deg[reached] = np.nan
            self.stopped_by_limit[reached] = True

    def _check_contacts(self) -> None:
        xy = self.pose[:, :2]
        n = self.n
        if n > 1:
            d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
            iu = np.triu_indices(n, 1)
            self.min_pair_distance = min(self.min_pair_distance, float(d[iu].min()))
            contact = d < (self.radius[:, None] + self.radius[None, :])
            np.fill_diagonal(contact, False)
            new = contact & ~self._in_contact
            self.collisions += int(np.triu(new, 1).sum())
            self._in_contact = contact
        if len(self.obstacles) or len(self.walls):
            clearance = self.obstacle_clearance(xy) - self.radius
            self.min_obstacle_clearance = min(self.min_obstacle_clearance, float(clearance.min()))
            touching = clearance < 0.0
            self.obstacle_collisions += int((touching & ~self._in_obstacle).sum())
            self._in_obstacle = touching

    def _advance_scalar(self, steps: int, dt: float) -> None:
        """`steps` substeps of `_substep`, robot by robot in Python floats (bit-identical)."""
        n = self.n
        db, gain, lag, decay, slip1, direction, wr, track = self._scalar_constants(dt)
        en = self.enabled.tolist()
        power, dps, deg = self.power.tolist(), self.shaft_dps.tolist(), self.shaft_deg.tolist()
        stop, stopped = self.stop_at_deg.tolist(), self.stopped_by_limit.tolist()
        pose = self.pose.tolist()
        hist_t, hist_pose, nh = self._hist_t, self._hist_pose, len(self._hist_t)
        contact_s, substeps, t0 = self.params.contact_check_s, self._substeps, self._t0
        tt = self.t
        for _ in range(steps):
            for i in range(n):
                pw, di, si, sti = power[i], dps[i], deg[i], stop[i]
                for m in (0, 1):
                    p = pw[m] * en[i]  # (1)
                    ex = abs(p) - db[i][m]  # (2)
                    if not ex > 0.0:
                        ex = 0.0
                    target = ((p > 0.0) - (p < 0.0)) * ex * gain[i][m]
                    old, dcy = di[m], decay[i][m]
                    di[m] = target + (old - target) * dcy  # (3)
                    si[m] = si[m] + (target * dt + (old - target) * lag[i][m] * (1.0 - dcy))
                    s = sti[m]  # (4) a tacho target (NaN: none) reached coasts the motor
                    if s == s and ((si[m] >= s) if pw[m] >= 0 else (si[m] <= s)):
                        pw[m], sti[m], stopped[i][m] = 0.0, math.nan, True
                # (5) as _body_velocity, (6) as integrate_unicycle
                gl = di[LEFT] * _DEG2RAD * direction[i][LEFT] * wr[i] * slip1[i][LEFT]
                gr = di[RIGHT] * _DEG2RAD * direction[i][RIGHT] * wr[i] * slip1[i][RIGHT]
                pose[i] = _unicycle(pose[i], 0.5 * (gl + gr), (gr - gl) / track[i], dt)
            substeps += 1
            tt = t0 + substeps * dt
            hi = self._hist_i  # (7)
            hist_t[hi] = tt
            hist_pose[hi] = pose
            self._hist_i = (hi + 1) % nh
            if tt >= self._next_contact_check - 1e-12:
                self._check_contacts_scalar(pose)  # (8)
                self._next_contact_check = tt + contact_s
        self._substeps, self.t = substeps, tt
        self.pose = np.array(pose, dtype=float)
        self.power[:], self.shaft_dps[:], self.shaft_deg[:] = power, dps, deg
        self.stop_at_deg[:], self.stopped_by_limit[:] = stop, stopped

    def _scalar_constants(self, dt: float) -> tuple[list[Any], ...]:
        """What `_advance_scalar` reads but never changes, as Python floats, made once per
        substep length (the stepper calls it about 15 times a tick, for a few substeps each)."""
        if self._scalar_dt != dt:
            h = self.hidden
            self._scalar_lists = (
                h.deadband_power.tolist(), h.gain_dps_per_power.tolist(), h.lag_s.tolist(),
                np.exp(-dt / h.lag_s).tolist(),  # the same np.exp as (3)
                (1.0 - h.slip_fraction).tolist(), self.wheel_sign.tolist(),
                self.wheel_radius.tolist(), self.track.tolist())
            self._scalar_dt = dt
        return self._scalar_lists

    def _check_contacts_scalar(self, pose: list[list[float]]) -> None:
        """`_check_contacts` on Python floats: pairs by sqrt(dx*dx + dy*dy) as linalg.norm."""
        n = len(pose)
        rad = self.radius.tolist()
        if n > 1:
            best = math.inf
            inc = self._in_contact
            for i in range(n):
                xi, yi, ri = pose[i][0], pose[i][1], rad[i]
                for j in range(i + 1, n):
                    dx, dy = xi - pose[j][0], yi - pose[j][1]
                    d = math.sqrt(dx * dx + dy * dy)
                    if d < best:
                        best = d
                    c = d < ri + rad[j]
                    if c and not inc[i, j]:
                        self.collisions += 1
                    inc[i, j] = inc[j, i] = c
            self.min_pair_distance = min(self.min_pair_distance, best)
        if len(self.obstacles) or len(self.walls):
            circles, walls = self.obstacles.tolist(), self.walls.tolist()
            inob = self._in_obstacle
            for i in range(n):
                c = _clearance(pose[i][0], pose[i][1], circles, walls) - rad[i]
                self.min_obstacle_clearance = min(self.min_obstacle_clearance, c)
                touching = c < 0.0
                if touching and not inob[i]:
                    self.obstacle_collisions += 1
                inob[i] = touching

    def obstacle_clearance(self, xy: Array) -> Array:
        """Distance from each point to the nearest obstacle or wall surface (negative inside)."""
        return surface_clearance(xy, self.obstacles, self.walls)

    def _record(self) -> None:
        self._hist_t[self._hist_i] = self.t
        self._hist_pose[self._hist_i] = self.pose
        self._hist_i = (self._hist_i + 1) % len(self._hist_t)



_DEG2RAD = math.pi / 180.0  # np.deg2rad multiplies by this constant
_PI, _TWO_PI = math.pi, 2.0 * math.pi


def _unicycle(pose: list[float], v: float, w: float, dt: float) -> list[float]:
    """integrate_unicycle (nxtform.geometry) for one pose in Python floats, bit-identical."""
    x, y, th = pose
    dth = w * dt
    if abs(dth) < 1e-9:
        sinc, cosc = 1.0 - dth * dth / 6.0, dth / 2.0  # numpy's dth**2 is dth*dth
    else:
        sinc, cosc = math.sin(dth) / dth, (1.0 - math.cos(dth)) / dth
    ds = v * dt
    c, s = math.cos(th), math.sin(th)
    return [x + ds * (c * sinc - s * cosc), y + ds * (s * sinc + c * cosc),
            (th + dth + _PI) % _TWO_PI - _PI]


def _clearance(x: float, y: float, circles: list[list[float]], walls: list[list[float]]
               ) -> float:
    """surface_clearance (nxtform.geometry) for one point in Python floats, bit-identical."""
    best = math.inf
    for cx, cy, r in circles:
        dx, dy = x - cx, y - cy
        best = min(best, math.sqrt(dx * dx + dy * dy) - r)
    for x0, y0, x1, y1 in walls:
        ox, oy = max(x0 - x, x - x1, 0.0), max(y0 - y, y - y1, 0.0)
        outside = math.sqrt(ox * ox + oy * oy)
        best = min(best, outside if outside > 0 else -min(x - x0, x1 - x, y - y0, y1 - y))
    return best


def _scalar_math_matches_numpy() -> bool:
    """math.sin/cos give numpy's bits on this machine (numpy may use other SIMD kernels)."""
    x = np.random.default_rng(0).uniform(-4.0, 4.0, 4096)
    x = np.concatenate([x, x * 1e-3, x * 1e-8])
    xs = x.tolist()
    return (np.sin(x).tolist() == [math.sin(a) for a in xs]
            and np.cos(x).tolist() == [math.cos(a) for a in xs])


_SCALAR_MATH_MATCHES_NUMPY = _scalar_math_matches_numpy()
