"""The guiding vector field of the seed paper (eqs 4-7), in a form continuous through w_t = 0.

The seed puts the target's centre of rotation at x_cr = x_t + r_t cos(theta_t + sgn(w_t)
sgn(v_t) pi/2) (eqs 4-5) and asks a follower to head along theta_d = gamma_c + sgn(w_t) (pi/2 +
atan(k_r e_r)), with e_r = r_c - r_t (eqs 6-7). Written in the target's frame with the signed
curvature kappa = w_t / v_t and the follower's offset (dx, dy) from the target, the same field is

    D       = sqrt((kappa dx)^2 + (1 - kappa dy)^2)          (= |kappa| r_c)
    tau     = atan2(kappa dx, 1 - kappa dy)                  (tangent of the circle through the
                                                              follower, relative to theta_t)
    e_y     = (2 dy - kappa (dx^2 + dy^2)) / (1 + D)         (= sgn(kappa)(r_t - r_c), signed
                                                              offset to the left of the path)
    theta_d = theta_t + tau - atan(k_r e_y)

which equals eqs 6-7 for every kappa != 0 and is, at kappa = 0, the straight-line field
theta_d = theta_t - atan(k_r e_y): no switch, no division by w_t, no large radii. The only
singular place left is the centre of rotation itself (D -> 0), where the follower heads for the
target instead. One change of ours: inside the target's turn (D < 1) the gain is
k_r / max(D, D_GAIN_MIN), so a follower there closes its lateral error at the target's pace
(the seed's closes at D v_t: near nothing for a follower near the centre of a slow turn). See
docs/control.md for the derivation, the change and the partial derivatives used by the
tracking law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nxtform.geometry import Array

# Below this speed the target is treated as standing still: the field becomes the line field
# along its heading (kappa = 0) instead of dividing by v_t.
V_STILL = 1e-6
# |kappa| r_c below which the follower is taken to sit on the centre of rotation.
D_CENTRE = 1e-3
# Inside the target's turn (D < 1) the approach gain is k_r / max(D, D_GAIN_MIN): the lateral
# error then closes at the target's pace (rate k_r v_t), not at the follower's own slower one
# (k_r D v_t); outside (D >= 1) and on a line the field is the seed's.
D_GAIN_MIN = 0.5


@dataclass
class FieldSample:
    """The field at each follower: desired heading and what the tracking law needs of it."""

    theta_d: Array  # desired heading (rad, world frame)
    e_y: Array  # signed offset to the left of the (concentric) path, m
    dtheta_ddx: Array  # partial derivatives of theta_d w.r.t. the offset in the target frame
    dtheta_ddy: Array
    at_centre: Array  # bool: follower on the centre of rotation (field undefined there)
    tau: Array  # angle of the follower about the centre from the target (= tangent rotation)
    radius_ratio: Array  # D = r_c / r_t, the follower's circle over the target's (1 on a line)


def curvature(v: Array, w: Array) -> Array:
    """Signed path curvature w / v, taken as 0 for a standing target (sgn(0) handled)."""
    still = np.abs(v) < V_STILL
    return np.where(still, 0.0, w / np.where(still, 1.0, v))


def field(dx: Array, dy: Array, theta_t: Array, kappa: Array, k_r: float) -> FieldSample:
    """Evaluate the field for followers at offsets (dx, dy) in their targets' frames.

    The centre-of-rotation case costs its `np.where`s only on a tick where some follower is
    there (rare): each numpy call has a fixed cost that dominates at a handful of robots, and
    the values are the same either way (tests/control/test_small_team_paths.py)."""
    a = kappa * dx
    b = 1.0 - kappa * dy
    d = np.sqrt(a * a + b * b)
    at_centre = d < D_CENTRE
    centre = bool(at_centre.any())
    d_safe = np.where(at_centre, 1.0, d) if centre else d
    d2_safe = d_safe * d_safe
    tau = np.arctan2(a, b)
    e_y = (2.0 * dy - kappa * (dx * dx + dy * dy)) / (1.0 + d)  # 1 + d >= 1: always safe
    dc = np.minimum(np.maximum(d_safe, D_GAIN_MIN), 1.0)
    g = 1.0 / dc
    ke = k_r * g * e_y
    theta_d = theta_t + tau - np.arctan(ke)
    # Partial derivatives (docs/control.md): d tau / d(dx, dy) and d e_y / d(dx, dy), and of
    # the gain's 1 / D where it applies (D_GAIN_MIN < D < 1).
    gain = k_r / (1.0 + ke * ke)
    dtau_dx = kappa * b / d2_safe
    dtau_dy = kappa * a / d2_safe
    dey_dx = -a / d_safe
    dey_dy = b / d_safe
    dg = np.where((d_safe > D_GAIN_MIN) & (d_safe < 1.0), -e_y / (dc * dc * d_safe), 0.0)
    dtheta_ddx = dtau_dx - gain * (g * dey_dx + dg * kappa * a)
    dtheta_ddy = dtau_dy - gain * (g * dey_dy - dg * kappa * b)
    if centre:
        # At the centre the follower heads for its target (bearing), whose rate is not fed
        # forward.
        bearing = np.arctan2(-dy, -dx) + theta_t
        theta_d = np.where(at_centre, bearing, theta_d)
        dtheta_ddx = np.where(at_centre, 0.0, dtheta_ddx)
        dtheta_ddy = np.where(at_centre, 0.0, dtheta_ddy)
    return FieldSample(theta_d, e_y, dtheta_ddx, dtheta_ddy, at_centre, tau, d)


def centre_of_rotation(x: float, y: float, theta: float, v: float, w: float) -> tuple[float, float]:
    """The seed's eqs 4-5: centre of the target's circle (inf for a straight-line target)."""
    if abs(w) < 1e-12 or abs(v) < V_STILL:
        return (np.inf, np.inf)
    r = abs(v / w)
    ang = theta + np.sign(w) * np.sign(v) * np.pi / 2
    return (x + r * np.cos(ang), y + r * np.sin(ang))
