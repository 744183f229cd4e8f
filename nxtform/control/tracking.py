"""Tracking laws: robot poses and slot references in, body commands (v, w) out, for all robots.

`Controller` is the one interface a user's own law has to meet. Two laws ship behind it:
- `VectorFieldController`, the seed paper's law: heading from the vector field and V2 = e_theta^2
  / 2, speed from V1 = e_l^2 / 2 (docs/control.md), with each of its singularities handled;
- `PurePursuitController`, a plain baseline that steers for a point ahead of the slot.
Both are vectorised: one call computes every robot's command with no Python loop over robots.

The vector-field law carries integral action (docs/control.md §3.1): per-robot corrections of
the turn rate and the speed, integrated from e_theta and the along-path lag near the slot, that
reject constant turn-rate and speed biases (a motor's gain and deadband against the nominal
calibration). It integrates only when `compute` is given `dt`; `reset(mask)` zeroes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from nxtform.control import vectorfield
from nxtform.geometry import Array, wrap

# Columns of a reference array (N, 5), as built by formation.slot_states.
X, Y, THETA, V, W = range(5)


@dataclass
class ControlOutput:
    """Commands and the errors they were computed from, one entry per robot."""

    v: Array  # m/s
    w: Array  # rad/s
    e_l: Array  # distance to the slot reference, m
    e_theta: Array  # heading error to the field's theta_d, rad
    e_y: Array  # lateral offset from the slot's path, m
    # Robots whose reference stands (the end of a path: they park on it); None: not known.
    standing: Array | None = None
    # The speed the law gives each robot as if it headed along the field's theta_d (its
    # creep floor and sign applied; a parking robot's own v); None: not known.
    v_aligned: Array | None = None


class Controller(Protocol):
    """A tracking law: poses `(N, 3)` and references `(N, 5)` -> commands for every robot.

    `dt` is the time (s) since the previous call, a scalar or one per robot (0 holds a robot's
    internal state); None, as in one-off calls, advances no state. `reset(mask)` clears the
    internal state of the robots in `mask` (dropped from the formation, or given another slot).
    A stateless law ignores both.
    """

    name: str

    def compute(
        self, poses: Array, refs: Array, dt: float | Array | None = None
    ) -> ControlOutput: ...

    def reset(self, mask: Array) -> None: ...


def _offsets(poses: Array, refs: Array) -> tuple[Array, Array, Array, Array]:
    """Follower offsets (dx, dy) in each reference's frame, plus world deltas (ex, ey)."""
    ex = poses[:, 0] - refs[:, X]
    ey = poses[:, 1] - refs[:, Y]
    c, s = np.cos(refs[:, THETA]), np.sin(refs[:, THETA])
    return c * ex + s * ey, -s * ex + c * ey, ex, ey


def _travel_frame(backwards: Array, poses: Array, refs: Array, dx: Array, dy: Array
                  ) -> tuple[Array | None, Array, Array, Array, Array, Array]:
    """A target moving backwards is followed in the travel frame (heading + pi): the sign
    per robot (None when no target moves backwards: the numpy calls of the flip are then
    left out, the values being the same), theta_t, theta_c, |v_t| and the offsets in it
    (rotated by pi when flipped)."""
    if not backwards.any():
        return None, refs[:, THETA], poses[:, 2], refs[:, V], dx, dy
    flip = np.where(backwards, np.pi, 0.0)
    sign = np.where(backwards, -1.0, 1.0)
    return (sign, refs[:, THETA] + flip, poses[:, 2] + flip, np.abs(refs[:, V]), sign * dx,
            sign * dy)


@dataclass
class VectorFieldController:
    """The seed's vector-field law.

    Speed from V1 (`speed_law`): "arc" (default) v_c = D (v_t - k_l s) / cos(theta_c - theta_t -
    tau) on the arc length s along the follower's concentric circle, or the seed's v_c = (v_t
    cos q_t + k_l e_l) / cos q_c on the straight distance e_l. Either division is made safe as
    cos / max(cos^2, cos_floor^2): the exact law wherever |cos| >= cos_floor, going smoothly to
    zero there (the creep floor below then keeps a moving robot moving). w_c = dtheta_d/dt -
    k_theta e_theta gives dV2/dt = -k_theta e_theta^2, with dtheta_d/dt from the field's partial
    derivatives for a constant curvature (a changing curvature's term is left out).
    """

    k_l: float = 1.0
    k_theta: float = 3.0
    k_r: float = 4.0
    cos_floor: float = 0.3
    # Slowest forward speed as a fraction of the target's: a robot ahead of its slot creeps on
    # (and keeps closing on the path) while the target catches up, instead of standing still
    # or reversing away from the path. The floor rises to the target's speed for a robot
    # `creep_offset_m` or more off the path, so that it still gets onto the path quickly.
    # Set reverse_allowed for the seed's unclipped law.
    creep: float = 0.2
    creep_offset_m: float = 0.4
    # Within this distance of a standing target a robot only turns to its heading.
    park_tol_m: float = 0.01
    reverse_allowed: bool = False
    # "arc": V1 = s^2 / 2 on the arc length s from the target along the follower's concentric
    # circle (docs/control.md); "seed": V1 = e_l^2 / 2 on the straight distance (the paper's).
    speed_law: str = "arc"
    # Integral action (docs/control.md §3.1): w += u_w with du_w/dt = -k_i_theta e_theta, and
    # v's (v_t - k_l s) += u_v with du_v/dt = -k_i_s s. It integrates only near the slot
    # (|e_y|, |s| < i_gate_m and |e_theta| < i_gate_rad) once the robot has stayed there for
    # i_dwell_s (so not the proportional law's own approach transient), with a moving target,
    # while the creep floor is not holding the speed (u_v only), and for robots whose `dt` is
    # > 0; each correction is clamped to its limit, and a step's dt to i_dt_max.
    integral: bool = True
    k_i_theta: float = 1.0  # 1/s^2
    k_i_s: float = 0.25  # 1/s^2
    i_w_max: float = 0.6  # rad/s
    i_v_max: float = 0.06  # m/s
    i_gate_m: float = 0.1
    i_gate_rad: float = 0.3
    i_dwell_s: float = 2.0
    i_dt_max: float = 0.2  # s
    name: str = "vf"
    # Integrator state (N,): the turn-rate and speed corrections now.
    u_w: Array = field(default_factory=lambda: np.zeros(0), init=False, repr=False,
                       compare=False)
    u_v: Array = field(default_factory=lambda: np.zeros(0), init=False, repr=False,
                       compare=False)
    # Time each robot has stayed within the gate (s).
    dwell: Array = field(default_factory=lambda: np.zeros(0), init=False, repr=False,
                         compare=False)

    def reset(self, mask: Array | None = None) -> None:
        """Zero the integrators of the robots in `mask` (all robots when None)."""
        m = np.ones(self.u_w.shape, dtype=bool) if mask is None else np.asarray(mask, bool)
        if m.shape == self.u_w.shape and m.any():  # none: the loop's usual call, nothing to do
            self.u_w = np.where(m, 0.0, self.u_w)
            self.u_v = np.where(m, 0.0, self.u_v)
            self.dwell = np.where(m, 0.0, self.dwell)

    def compute(
        self, poses: Array, refs: Array, dt: float | Array | None = None
    ) -> ControlOutput:
        """Every robot's command from its pose and its slot reference.

        The rare cases (a target moving backwards, a follower at the centre of rotation, a
        standing target) cost their extra numpy calls only on a tick that has one: each call
        has a fixed cost (about a microsecond) that dominates at a handful of robots, and
        the values are the same either way (tests/control/test_small_team_paths.py)."""
        n = len(poses)
        if self.u_w.shape != (n,):
            self.u_w, self.u_v, self.dwell = np.zeros(n), np.zeros(n), np.zeros(n)
        if n <= SMALL_TEAM:
            return _small_team_law(self, poses, refs, dt)
        dx, dy, ex, ey = _offsets(poses, refs)
        v_t = refs[:, V]
        w_t = refs[:, W]
        # A target moving backwards is followed in the travel frame (heading + pi); the robot
        # then drives backwards too (the seed's "minus pi when v_t < 0").
        backwards = v_t < 0.0
        sign, theta_t, theta_c, speed_t, dxt, dyt = _travel_frame(backwards, poses, refs, dx, dy)
        kappa = vectorfield.curvature(speed_t, w_t)
        f = vectorfield.field(dxt, dyt, theta_t, kappa, self.k_r)

        # V1: distance to the target point (and, for the seed's law and parking, the bearing
        # phi from follower to target).
        e_l = np.hypot(ex, ey)
        # Arc length from the target to the follower about the common centre (> 0: ahead).
        curved = np.abs(kappa) > 1e-9
        s_arc = np.where(curved, f.tau / np.where(curved, kappa, 1.0), dxt)
        standing = speed_t < vectorfield.V_STILL
        stands = bool(standing.any())
        phi = self._bearing(theta_t, e_l, ex, ey) if stands or self.speed_law == "seed" else None
        e_theta = wrap(theta_c - f.theta_d)
        u_v = (self.u_v * ~standing if stands else self.u_v) if self.integral else 0.0
        if self.speed_law == "seed":
            assert phi is not None
            v_c = ((speed_t * np.cos(theta_t - phi) + self.k_l * e_l)
                   * self._inv_cos(theta_c - phi) + u_v)
            v_al = v_c  # the speed once aligned: the seed's law has no other
        else:
            # The follower's concentric circle is D times the target's, so it must go D times
            # faster; aligned with the field (heading theta_d), at its 1/cos.
            pace = f.radius_ratio * (speed_t - self.k_l * s_arc + u_v)
            v_c = pace * self._inv_cos(theta_c - theta_t - f.tau)
            v_al = pace * self._inv_cos(f.theta_d - theta_t - f.tau)
        v_c, v_al, floored = self._creep_floor(f, speed_t, standing, stands, v_c, v_al)

        # V2: heading error to the field, and the field's rate along the robot's motion.
        rel = theta_c - theta_t
        ddx = v_c * np.cos(rel) - speed_t + w_t * dyt
        ddy = v_c * np.sin(rel) - w_t * dxt
        dtheta_d = w_t + f.dtheta_ddx * ddx + f.dtheta_ddy * ddy
        if f.at_centre.any():
            dtheta_d = np.where(f.at_centre, 0.0, dtheta_d)
        w_c = dtheta_d - self.k_theta * e_theta
        if self.integral:
            w_c = w_c + (self.u_w * ~standing if stands else self.u_w)
            if dt is not None:  # after use: this tick's errors act from the next tick
                self._integrate(dt, e_theta, s_arc, f.e_y, standing | f.at_centre, floored)
        e_y = f.e_y
        if sign is not None:
            v_c = sign * v_c
            v_al = sign * v_al
            e_y = sign * e_y
        if stands:
            assert phi is not None
            v_c, w_c, e_theta = self._park(poses, refs, standing, phi, e_l, v_c, w_c, e_theta)
            v_al = np.where(standing, v_c, v_al)
        return ControlOutput(v_c, w_c, e_l, e_theta, e_y, standing, v_al)

    def _creep_floor(self, f: vectorfield.FieldSample, speed_t: Array, standing: Array,
                     stands: bool, v_c: Array, v_al: Array) -> tuple[Array, Array, Array]:
        """(v, v_aligned, floored): both speeds raised to the creep floor (unless
        `reverse_allowed`), robots parking on a standing target left as they are; `floored`,
        where the law's own speed was raised (the integrators' anti-windup)."""
        if self.reverse_allowed:
            return v_c, v_al, np.zeros(len(v_c), dtype=bool)
        off = np.minimum(1.0, np.abs(f.e_y) / self.creep_offset_m)
        floor = speed_t * (self.creep + (1.0 - self.creep) * off)
        below = v_c < floor
        if stands:
            return (np.where(standing, v_c, np.maximum(v_c, floor)),
                    np.where(standing, v_al, np.maximum(v_al, floor)), ~standing & below)
        return np.maximum(v_c, floor), np.maximum(v_al, floor), below

    def _inv_cos(self, angle: Array) -> Array:
        """1 / cos(angle), regularised where |cos| < `cos_floor` (it goes back to 0 through
        cos / cos_floor^2 instead of blowing up, sign kept)."""
        cq = np.cos(angle)
        return cq / np.maximum(cq * cq, self.cos_floor**2)

    def _park(self, poses: Array, refs: Array, standing: Array, phi: Array, e_l: Array,
              v_c: Array, w_c: Array, e_theta: Array) -> tuple[Array, Array, Array]:
        """(v, w, e_theta) with the robots of a standing target (the end of a path) parking:
        it is a point to park on, where a field that needs motion to pull a robot onto the
        line cannot. Drive to the point, forwards or backwards whichever faces it, then turn
        to the target's heading."""
        toward = np.cos(poses[:, 2] - phi)
        face = np.where(toward >= 0.0, phi, phi + np.pi)
        far = e_l > self.park_tol_m
        e_park = wrap(poses[:, 2] - np.where(far, face, refs[:, THETA]))
        v_c = np.where(standing, self.k_l * e_l * toward * far, v_c)
        w_c = np.where(standing, refs[:, W] - self.k_theta * e_park, w_c)
        return v_c, w_c, np.where(standing, e_park, e_theta)

    @staticmethod
    def _bearing(theta_t: Array, e_l: Array, ex: Array, ey: Array) -> Array:
        """The bearing phi from each follower to its target; the target's own heading where
        they coincide (phi undefined)."""
        return np.where(e_l < 1e-6, theta_t, np.arctan2(-ey, -ex))

    def _integrate(
        self, dt: float | Array, e_theta: Array, s_arc: Array, e_y: Array, off: Array,
        floored: Array,
    ) -> None:
        """One step of the integrators, for the robots near their slot (conditional
        integration: far from the slot the vector field's own convergence rules)."""
        # min(max(...)), not np.clip: the same values at a third of the fixed cost.
        step = np.minimum(np.maximum(dt, 0.0), self.i_dt_max)
        near = (
            ~off & (np.abs(e_y) < self.i_gate_m) & (np.abs(s_arc) < self.i_gate_m)
            & (np.abs(e_theta) < self.i_gate_rad)
        )
        self.dwell = np.where(near, self.dwell + step, 0.0)
        step = np.where(near & (self.dwell >= self.i_dwell_s), step, 0.0)
        self.u_w = np.minimum(np.maximum(self.u_w - self.k_i_theta * e_theta * step,
                                         -self.i_w_max), self.i_w_max)
        step_v = np.where(floored, 0.0, step)
        self.u_v = np.minimum(np.maximum(self.u_v - self.k_i_s * s_arc * step_v,
                                         -self.i_v_max), self.i_v_max)


# Up to this many robots `VectorFieldController.compute` runs `_small_team_law`: the same law
# on Python floats, three numpy calls in all instead of some 90 (each about a microsecond
# whatever the team's size); beyond it the numpy law is the faster (measured on CPU time: 35
# against 62 us at 4 robots, 56 against 65 at 8, the two even at 10).
SMALL_TEAM = 8
_TWO_PI = 2.0 * math.pi


def _wrap1(a: float) -> float:
    """`geometry.wrap` of one angle, the same expression on a Python float."""
    return (a + math.pi) % _TWO_PI - math.pi


def _small_team_law(law: VectorFieldController, poses: Array, refs: Array,
                    dt: float | Array | None) -> ControlOutput:
    """`VectorFieldController.compute` for a handful of robots: each step of the numpy law
    written on Python floats, in the same order of operations and with the same team-wide
    choices of the rare cases (a target moving backwards, a follower at the centre of
    rotation, a standing target), and the transcendental functions whose numpy results are
    not libm's (arctan2, arctan, hypot) taken by numpy for all robots at once. The result is
    the numpy law's bit for bit (tests/control/test_small_team_paths.py)."""
    team = _SmallTeam(law, poses.tolist(), refs.tolist())
    n = len(team.P)
    dts = None if dt is None else _per_robot(dt, n)
    u_w, u_v, dwell = law.u_w.tolist(), law.u_v.tolist(), law.dwell.tolist()
    rows = [team.robot(i, u_w, u_v, dwell, dts) for i in range(n)]
    if law.integral and dts is not None:
        law.u_w, law.u_v, law.dwell = np.array(u_w), np.array(u_v), np.array(dwell)
    v, w, e_theta, e_y, v_al = zip(*rows, strict=True)
    return ControlOutput(np.array(v), np.array(w), np.array(team.e_l), np.array(e_theta),
                         np.array(e_y), np.array(team.standing, dtype=bool), np.array(v_al))


def _per_robot(dt: float | Array, n: int) -> list[float]:
    """`dt` broadcast to n robots as Python floats (the loop's is one per robot already:
    no broadcast_to: 1 against 6 us)."""
    a = np.asarray(dt, dtype=float)
    if a.shape == (n,):
        return a.tolist()
    return np.broadcast_to(a, (n,)).tolist()


class _SmallTeam:
    """`_small_team_law`'s per-robot values before the law proper: the offsets in the travel
    frame, the field's geometry, and the results of the batched numpy calls."""

    def __init__(self, law: VectorFieldController, P: list[list[float]],
                 R: list[list[float]]) -> None:
        self.law, self.P, self.R = law, P, R
        n = len(P)
        ex = [P[i][0] - R[i][X] for i in range(n)]
        ey = [P[i][1] - R[i][Y] for i in range(n)]
        self.flipped = any(r[V] < 0.0 for r in R)
        self.dxt: list[float] = []
        self.dyt: list[float] = []
        self.theta_t: list[float] = []
        self.theta_c: list[float] = []
        self.speed_t: list[float] = []
        self.sign: list[float] = []
        self.kappa: list[float] = []
        self.a: list[float] = []
        self.b: list[float] = []
        self.d: list[float] = []
        for i in range(n):
            self._frame(P[i], R[i], ex[i], ey[i])
        self.at_centre = [d < vectorfield.D_CENTRE for d in self.d]
        self.standing = [sp < vectorfield.V_STILL for sp in self.speed_t]
        self.stands = any(self.standing)
        # One numpy call for every arctan2 (the field's tau; the bearing phi where the seed's
        # law or parking needs it; the bearing at the centre), one for the hypot, one for the
        # arctan.
        need_phi = self.stands or law.speed_law == "seed"
        centre = [i for i in range(n) if self.at_centre[i]]
        ys = self.a + ([-v for v in ey] if need_phi else []) + [-self.dyt[i] for i in centre]
        xs = self.b + ([-v for v in ex] if need_phi else []) + [-self.dxt[i] for i in centre]
        atan2 = np.arctan2(ys, xs).tolist()
        self.tau = atan2[:n]
        self.e_l: list[float] = np.hypot(ex, ey).tolist()
        self.e_y = [(2.0 * self.dyt[i] - self.kappa[i] * (self.dxt[i] * self.dxt[i]
                                                           + self.dyt[i] * self.dyt[i]))
                    / (1.0 + self.d[i]) for i in range(n)]
        self.dc = [min(max(1.0 if self.at_centre[i] else self.d[i], vectorfield.D_GAIN_MIN),
                       1.0) for i in range(n)]
        self.g = [1.0 / dc for dc in self.dc]
        self.ke = [law.k_r * self.g[i] * self.e_y[i] for i in range(n)]
        self.atan_ke = np.arctan(self.ke).tolist()
        self.phi = ([self.theta_t[i] if self.e_l[i] < 1e-6 else atan2[n + i] for i in range(n)]
                    if need_phi else [])
        self.bearing = dict(zip(centre, atan2[len(atan2) - len(centre):], strict=True))

    def _frame(self, p: list[float], r: list[float], ex: float, ey: float) -> None:
        """One robot's offsets in its target's travel frame (`_offsets`, `_travel_frame`),
        curvature and the field's a, b, D."""
        c, s = math.cos(r[THETA]), math.sin(r[THETA])
        dx, dy = c * ex + s * ey, -s * ex + c * ey
        if self.flipped:
            back = r[V] < 0.0
            flip = math.pi if back else 0.0
            sign = -1.0 if back else 1.0
            self.theta_t.append(r[THETA] + flip)
            self.theta_c.append(p[2] + flip)
            speed = abs(r[V])
            dx, dy = sign * dx, sign * dy
            self.sign.append(sign)
        else:
            self.theta_t.append(r[THETA])
            self.theta_c.append(p[2])
            speed = r[V]
        self.speed_t.append(speed)
        self.dxt.append(dx)
        self.dyt.append(dy)
        k = 0.0 if abs(speed) < vectorfield.V_STILL else r[W] / speed
        self.kappa.append(k)
        a, b = k * dx, 1.0 - k * dy
        self.a.append(a)
        self.b.append(b)
        self.d.append(math.sqrt(a * a + b * b))

    def robot(self, i: int, u_w: list[float], u_v: list[float], dwell: list[float],
              dts: list[float] | None) -> tuple[float, float, float, float, float]:
        """Robot i's (v, w, e_theta, e_y, v_aligned); its integrators in the lists stepped by
        dts[i]."""
        law, cos = self.law, math.cos
        sp, k, d, st, centre = (self.speed_t[i], self.kappa[i], self.d[i], self.standing[i],
                                self.at_centre[i])
        w_t, theta_t, theta_c, tau = self.R[i][W], self.theta_t[i], self.theta_c[i], self.tau[i]
        # The field's heading and its partial derivatives (vectorfield.field).
        d_safe = 1.0 if centre else d
        d2_safe = d_safe * d_safe
        theta_d = theta_t + tau - self.atan_ke[i]
        gain = law.k_r / (1.0 + self.ke[i] * self.ke[i])
        a, b = self.a[i], self.b[i]
        g, e_y = self.g[i], self.e_y[i]
        dc = self.dc[i]
        dg = (-e_y / (dc * dc * d_safe)) if vectorfield.D_GAIN_MIN < d_safe < 1.0 else 0.0
        dth_dx = k * b / d2_safe - gain * (g * (-a / d_safe) + dg * k * a)
        dth_dy = k * a / d2_safe - gain * (g * (b / d_safe) - dg * k * b)
        if centre:
            theta_d = self.bearing[i] + theta_t
            dth_dx = dth_dy = 0.0
        # V1: the speed.
        s_arc = tau / k if abs(k) > 1e-9 else self.dxt[i]
        e_theta = _wrap1(theta_c - theta_d)
        keep = 0.0 if st else 1.0
        uv = (u_v[i] * keep if self.stands else u_v[i]) if law.integral else 0.0
        floor2 = law.cos_floor**2
        if law.speed_law == "seed":
            cq = cos(theta_c - self.phi[i])
            inv_cos = cq / max(cq * cq, floor2)
            v_c = (sp * cos(theta_t - self.phi[i]) + law.k_l * self.e_l[i]) * inv_cos + uv
            v_al = v_c
        else:
            pace = d * (sp - law.k_l * s_arc + uv)
            cq = cos(theta_c - theta_t - tau)
            v_c = pace * (cq / max(cq * cq, floor2))
            cq = cos(theta_d - theta_t - tau)  # aligned with the field
            v_al = pace * (cq / max(cq * cq, floor2))
        floored = False
        if not law.reverse_allowed:
            off = min(1.0, abs(self.e_y[i]) / law.creep_offset_m)
            floor = sp * (law.creep + (1.0 - law.creep) * off)
            floored = v_c < floor and not st
            if not st:
                v_c = max(v_c, floor)
                v_al = max(v_al, floor)
        # V2: the turn rate.
        rel = theta_c - theta_t
        ddx = v_c * cos(rel) - sp + w_t * self.dyt[i]
        ddy = v_c * math.sin(rel) - w_t * self.dxt[i]
        w_c = (0.0 if centre else w_t + dth_dx * ddx + dth_dy * ddy) - law.k_theta * e_theta
        if law.integral:
            w_c = w_c + (u_w[i] * keep if self.stands else u_w[i])
            if dts is not None:
                self._integrate(i, dts[i], e_theta, s_arc, floored, u_w, u_v, dwell)
        e_y = self.e_y[i]
        if self.flipped:
            v_c, e_y, v_al = self.sign[i] * v_c, self.sign[i] * e_y, self.sign[i] * v_al
        if st:
            v_c, w_c, e_theta = self._park(i)
            v_al = v_c
        return v_c, w_c, e_theta, e_y, v_al

    def _integrate(self, i: int, dt: float, e_theta: float, s_arc: float, floored: bool,
                   u_w: list[float], u_v: list[float], dwell: list[float]) -> None:
        """`VectorFieldController._integrate` for robot i."""
        law = self.law
        step = min(max(dt, 0.0), law.i_dt_max)
        near = (not (self.standing[i] or self.at_centre[i]) and abs(self.e_y[i]) < law.i_gate_m
                and abs(s_arc) < law.i_gate_m and abs(e_theta) < law.i_gate_rad)
        dwell[i] = dwell[i] + step if near else 0.0
        step = step if near and dwell[i] >= law.i_dwell_s else 0.0
        u_w[i] = min(max(u_w[i] - law.k_i_theta * e_theta * step, -law.i_w_max), law.i_w_max)
        step_v = 0.0 if floored else step
        u_v[i] = min(max(u_v[i] - law.k_i_s * s_arc * step_v, -law.i_v_max), law.i_v_max)

    def _park(self, i: int) -> tuple[float, float, float]:
        """`VectorFieldController._park` for robot i (its target stands)."""
        law, th, phi, e_l = self.law, self.P[i][2], self.phi[i], self.e_l[i]
        toward = math.cos(th - phi)
        face = phi if toward >= 0.0 else phi + math.pi
        far = e_l > law.park_tol_m
        e_park = _wrap1(th - (face if far else self.R[i][THETA]))
        return (law.k_l * e_l * toward * (1.0 if far else 0.0),
                self.R[i][W] - law.k_theta * e_park, e_park)


@dataclass
class PurePursuitController:
    """Baseline: steer on an arc through a point `lookahead_m` ahead of the slot reference.

    Speed is the slot's speed plus k_v times the slot's lead along its heading; the turn rate
    follows the pure-pursuit arc (w = 2 v sin(alpha) / L), with a minimum turn gain so a robot
    that has stopped still turns toward its goal.
    """

    lookahead_m: float = 0.25
    k_v: float = 0.6
    k_turn: float = 1.5
    name: str = "pursuit"

    def reset(self, mask: Array | None = None) -> None:
        """Stateless: nothing to reset."""

    def compute(
        self, poses: Array, refs: Array, dt: float | Array | None = None
    ) -> ControlOutput:
        dx, dy, ex, ey = _offsets(poses, refs)
        c, s = np.cos(refs[:, THETA]), np.sin(refs[:, THETA])
        gx = refs[:, X] + self.lookahead_m * c - poses[:, 0]
        gy = refs[:, Y] + self.lookahead_m * s - poses[:, 1]
        dist = np.maximum(np.hypot(gx, gy), 1e-6)
        alpha = wrap(np.arctan2(gy, gx) - poses[:, 2])
        v = np.maximum(refs[:, V] - self.k_v * dx, 0.0) * np.maximum(np.cos(alpha), 0.0)
        w = 2.0 * v * np.sin(alpha) / dist + self.k_turn * alpha * (v < 0.05)
        e_theta = wrap(poses[:, 2] - refs[:, THETA])
        return ControlOutput(v, w, np.hypot(ex, ey), e_theta, dy)


CONTROLLERS = {"vf": VectorFieldController, "pursuit": PurePursuitController}


def make_controller(name: str) -> Controller:
    """A shipped controller by name (`vf` or `pursuit`)."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(f"expected one of {', '.join(CONTROLLERS)}, got {name!r}") from None
