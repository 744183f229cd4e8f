"""SE(2) helpers on pose arrays `(N, 3)` = x, y, theta; radians, wrapped to [-pi, pi)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def wrap(angle: ArrayLike) -> Array:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def wrap_angle(angle: float) -> float:
    """One angle wrapped to (-pi, pi], without numpy's per-call cost (the path's state is
    computed one target at a time); `wrap` is the array form."""
    return math.atan2(math.sin(angle), math.cos(angle))


def rotation(theta: float) -> Array:
    """2x2 rotation matrix of angle theta."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_frame(points: ArrayLike, origin: ArrayLike) -> Array:
    """Express world points `(N, 2)` in the frame of pose `origin` (x, y, theta)."""
    p = np.asarray(points, dtype=float)
    o = np.asarray(origin, dtype=float)
    d = p - o[:2]
    c, s = np.cos(o[2]), np.sin(o[2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def from_frame(points: ArrayLike, origin: ArrayLike) -> Array:
    """World coordinates of points `(N, 2)` given in the frame of pose `origin`."""
    p = np.asarray(points, dtype=float)
    o = np.asarray(origin, dtype=float)
    c, s = np.cos(o[2]), np.sin(o[2])
    return np.stack(
        [o[0] + c * p[..., 0] - s * p[..., 1], o[1] + s * p[..., 0] + c * p[..., 1]], axis=-1
    )


def integrate_unicycle(pose: Array, v: ArrayLike, w: ArrayLike, dt: float) -> Array:
    """Exact pose after moving for dt at constant (v, w): arcs, with the straight-line limit."""
    if (_SCALAR_TRIG_MATCHES_NUMPY and isinstance(dt, float) and pose.ndim == 2
            and len(pose) <= SMALL_POSES and np.shape(v) == np.shape(w) == (len(pose),)):
        return _small_unicycle(pose, v, w, dt)
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    th = pose[..., 2]
    dth = w * dt
    small = np.abs(dth) < 1e-9
    # sin(x)/x and (1-cos(x))/x, stable near 0.
    safe = np.where(small, 1.0, dth)
    sinc = np.where(small, 1.0 - dth**2 / 6.0, np.sin(safe) / safe)
    cosc = np.where(small, dth / 2.0, (1.0 - np.cos(safe)) / safe)
    ds = v * dt
    c, s = np.cos(th), np.sin(th)
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + ds * (c * sinc - s * cosc)
    out[..., 1] = pose[..., 1] + ds * (s * sinc + c * cosc)
    out[..., 2] = wrap(th + dth)
    return out


# Up to this many poses `integrate_unicycle` runs `_small_unicycle` (Python floats, where
# math's sin and cos give numpy's bits): the predictor's step each tick, 8 against 44 us at
# 4 robots on CPU time, 27 against 40 at 16.
SMALL_POSES = 20


def _small_unicycle(pose: Array, v: ArrayLike, w: ArrayLike, dt: float) -> Array:
    """`integrate_unicycle` for a few poses `(N, 3)` and one `dt` (the camera's smear passes
    one per pose, which goes the numpy way): each step of it on Python floats, in its
    order of operations (numpy's dth**2 is dth * dth), so the poses are its own bit for bit
    (tests/control/test_small_unicycle.py)."""
    rows = []
    for (x, y, th), vi, wi in zip(pose.tolist(), np.asarray(v, dtype=float).tolist(),
                                  np.asarray(w, dtype=float).tolist(), strict=True):
        dth = wi * dt
        if abs(dth) < 1e-9:
            sinc, cosc = 1.0 - dth * dth / 6.0, dth / 2.0
        else:
            sinc, cosc = math.sin(dth) / dth, (1.0 - math.cos(dth)) / dth
        ds = vi * dt
        c, s = math.cos(th), math.sin(th)
        rows.append((x + ds * (c * sinc - s * cosc), y + ds * (s * sinc + c * cosc),
                     (th + dth + math.pi) % _TWO_PI - math.pi))
    return np.array(rows, dtype=float).reshape(-1, 3)


_TWO_PI = 2.0 * math.pi


def _scalar_trig_matches_numpy() -> bool:
    """Whether math.sin and math.cos give numpy's bits on this machine (numpy may use SIMD
    kernels of its own), the small path's condition."""
    x = np.random.default_rng(0).uniform(-4.0, 4.0, 4096)
    x = np.concatenate([x, x * 1e-3, x * 1e-8])
    xs = x.tolist()
    return (np.sin(x).tolist() == [math.sin(a) for a in xs]
            and np.cos(x).tolist() == [math.cos(a) for a in xs])


_SCALAR_TRIG_MATCHES_NUMPY = _scalar_trig_matches_numpy()


def surface_clearance(xy: ArrayLike, circles: ArrayLike, walls: ArrayLike) -> Array:
    """Distance from each point `(N, 2)` to the nearest surface of circles `(M, 3)` x, y, r and
    axis-aligned walls `(K, 4)` x_min, y_min, x_max, y_max; negative inside; inf with none."""
    p_all = np.asarray(xy, dtype=float).reshape(-1, 2)
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    w = np.asarray(walls, dtype=float).reshape(-1, 4)
    best = np.full(len(p_all), np.inf)
    if len(c):
        dc = np.linalg.norm(p_all[:, None, :] - c[None, :, :2], axis=-1)
        best = np.minimum(best, (dc - c[None, :, 2]).min(axis=1))
    if len(w):
        lo, hi = w[None, :, :2], w[None, :, 2:]
        p = p_all[:, None, :]
        outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
        inside = np.minimum(p - lo, hi - p).min(axis=-1)
        dist = np.where(outside > 0, outside, -inside)
        best = np.minimum(best, dist.min(axis=1))
    return best
