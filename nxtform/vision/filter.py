"""Constant-velocity Kalman filter over (x, y, theta) for N robots at once, with angle wrap."""

from __future__ import annotations

import numpy as np

from nxtform.geometry import Array, wrap


class ConstantVelocityFilter:
    """Independent position/velocity filters on x, y and theta of each of N robots.

    State per robot and axis: value and rate; white-acceleration process noise `accel_psd`
    (per axis), measurement noise `meas_std` (per axis). Theta innovations are wrapped.
    """

    def __init__(self, n: int, accel_psd: tuple[float, float, float] = (4.0, 4.0, 60.0),
                 meas_std: tuple[float, float, float] = (0.0004, 0.0004, 0.005)) -> None:
        self.n = n
        self.x = np.zeros((n, 3))  # values
        self.v = np.zeros((n, 3))  # rates
        self.P = np.zeros((n, 3, 2, 2))
        self.t = np.full(n, -np.inf)  # time of the state
        self.initialised = np.zeros(n, bool)
        self.q = np.asarray(accel_psd, float)
        self.r = np.asarray(meas_std, float) ** 2

    def reset(self, i: int, pose: Array, t: float) -> None:
        """Start robot i's track at `pose` with zero velocity (velocity uncertain)."""
        self.x[i] = pose
        self.v[i] = 0.0
        self.P[i] = 0.0
        self.P[i, :, 0, 0] = self.r
        self.P[i, :, 1, 1] = np.array([1.0, 1.0, 10.0])
        self.t[i] = t
        self.initialised[i] = True

    def predicted(self, t: float) -> Array:
        """Poses (N, 3) extrapolated to time t (no state change)."""
        dt = np.where(self.initialised, t - self.t, 0.0)[:, None]
        out = self.x + self.v * dt
        out[:, 2] = wrap(out[:, 2])
        return out

    def update(self, idx: Array, poses: Array, t: float) -> Array:
        """Fuse measurements `poses` (K, 3) of robots `idx` (K,) at time t; returns the
        innovations (K, 3) (theta wrapped)."""
        idx = np.asarray(idx, int)
        dt = np.maximum(0.0, t - self.t[idx])[:, None]  # (K, 1)
        x, v, P = self.x[idx], self.v[idx], self.P[idx]  # (K,3), (K,3), (K,3,2,2)
        xp = x + v * dt
        d = dt[:, :, None]
        p00 = P[..., 0, 0] + 2 * d[..., 0] * P[..., 0, 1] + d[..., 0] ** 2 * P[..., 1, 1]
        p01 = P[..., 0, 1] + d[..., 0] * P[..., 1, 1]
        p11 = P[..., 1, 1]
        p00 = p00 + self.q * dt**3 / 3
        p01 = p01 + self.q * dt**2 / 2
        p11 = p11 + self.q * dt
        innov = np.asarray(poses, float) - xp
        innov[:, 2] = wrap(innov[:, 2])
        s = p00 + self.r
        k0, k1 = p00 / s, p01 / s
        xn = xp + k0 * innov
        xn[:, 2] = wrap(xn[:, 2])
        self.x[idx] = xn
        self.v[idx] = v + k1 * innov
        newP = np.empty_like(P)
        newP[..., 0, 0] = (1 - k0) * p00
        newP[..., 0, 1] = newP[..., 1, 0] = (1 - k0) * p01
        newP[..., 1, 1] = p11 - k1 * p01
        self.P[idx] = newP
        self.t[idx] = t
        return innov
