"""Tracking laws: robot poses and slot references in, body commands (v, w) out, for all robots.

`Controller` is the one interface a user's own law has to meet. Two laws ship behind it:
- `VectorFieldController`, the seed paper's law: heading from the vector field and V2 = e_theta^2
  / 2, speed from V1 = e_l^2 / 2 (docs/control.md), with each of its singularities handled;
- `PurePursuitController`, a plain baseline that steers for a point ahead of the slot.
Both are vectorised: one call computes every robot's command with no Python loop over robots.
"""

from __future__ import annotations

from dataclasses import dataclass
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


class Controller(Protocol):
    """A tracking law: poses `(N, 3)` and references `(N, 5)` -> commands for every robot."""

    name: str

    def compute(self, poses: Array, refs: Array) -> ControlOutput: ...


def _offsets(poses: Array, refs: Array) -> tuple[Array, Array, Array, Array]:
    """Follower offsets (dx, dy) in each reference's frame, plus world deltas (ex, ey)."""
    ex = poses[:, 0] - refs[:, X]
    ey = poses[:, 1] - refs[:, Y]
    c, s = np.cos(refs[:, THETA]), np.sin(refs[:, THETA])
    return c * ex + s * ey, -s * ex + c * ey, ex, ey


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
    name: str = "vf"

    def compute(self, poses: Array, refs: Array) -> ControlOutput:
        dx, dy, ex, ey = _offsets(poses, refs)
        v_t = refs[:, V]
        w_t = refs[:, W]
        # A target moving backwards is followed in the travel frame (heading + pi); the robot
        # then drives backwards too (the seed's "minus pi when v_t < 0").
        backwards = v_t < 0.0
        flip = np.where(backwards, np.pi, 0.0)
        theta_t = refs[:, THETA] + flip
        theta_c = poses[:, 2] + flip
        speed_t = np.abs(v_t)
        # Offsets in the travel frame: rotated by pi when flipped.
        sign = np.where(backwards, -1.0, 1.0)
        dxt, dyt = sign * dx, sign * dy
        kappa = vectorfield.curvature(speed_t, w_t)
        f = vectorfield.field(dxt, dyt, theta_t, kappa, self.k_r)

        # V1: distance to the target point and the bearing phi from follower to target.
        e_l = np.hypot(ex, ey)
        near = e_l < 1e-6  # phi undefined: take the target's own heading
        phi = np.where(near, theta_t, np.arctan2(-ey, -ex))
        q_t = theta_t - phi
        q_c = theta_c - phi
        if self.speed_law == "seed":
            cq = np.cos(q_c)
            inv_cos = cq / np.maximum(cq * cq, self.cos_floor**2)
            v_c = (speed_t * np.cos(q_t) + self.k_l * e_l) * inv_cos
        else:
            # Arc length from the target to the follower about the common centre; the
            # follower's concentric circle is D times the target's, so it must go D times faster.
            curved = np.abs(kappa) > 1e-9
            s_arc = np.where(curved, f.tau / np.where(curved, kappa, 1.0), dxt)
            cq = np.cos(theta_c - theta_t - f.tau)
            inv_cos = cq / np.maximum(cq * cq, self.cos_floor**2)
            v_c = f.radius_ratio * (speed_t - self.k_l * s_arc) * inv_cos
        standing = speed_t < vectorfield.V_STILL
        if not self.reverse_allowed:
            off = np.minimum(1.0, np.abs(f.e_y) / self.creep_offset_m)
            floor = speed_t * (self.creep + (1.0 - self.creep) * off)
            v_c = np.where(standing, v_c, np.maximum(v_c, floor))

        # V2: heading error to the field, and the field's rate along the robot's motion.
        e_theta = wrap(theta_c - f.theta_d)
        rel = theta_c - theta_t
        ddx = v_c * np.cos(rel) - speed_t + w_t * dyt
        ddy = v_c * np.sin(rel) - w_t * dxt
        dtheta_d = w_t + f.dtheta_ddx * ddx + f.dtheta_ddy * ddy
        dtheta_d = np.where(f.at_centre, 0.0, dtheta_d)
        w_c = dtheta_d - self.k_theta * e_theta
        v_c = sign * v_c
        if standing.any():
            # A standing target (the end of a path) is a point to park on, where a field that
            # needs motion to pull a robot onto the line cannot: drive to the point, forwards
            # or backwards whichever faces it, then turn to the target's heading.
            toward = np.cos(poses[:, 2] - phi)
            face = np.where(toward >= 0.0, phi, phi + np.pi)
            far = e_l > self.park_tol_m
            e_park = wrap(poses[:, 2] - np.where(far, face, refs[:, THETA]))
            v_c = np.where(standing, self.k_l * e_l * toward * far, v_c)
            w_c = np.where(standing, w_t - self.k_theta * e_park, w_c)
            e_theta = np.where(standing, e_park, e_theta)
        return ControlOutput(v_c, w_c, e_l, e_theta, sign * f.e_y)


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

    def compute(self, poses: Array, refs: Array) -> ControlOutput:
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
