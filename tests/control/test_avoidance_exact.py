"""The avoidance layer's shortcuts give the general path's values bit for bit, on random
inputs with the rare cases mixed in: the neighbour field's early exit (no pair can weigh) and
its masks left out when every robot is flown and seen, the safety filter's shares kept per
priority, the deadlock rule's `pinned` without `nearest`'s unit vectors (points inside
boxes, on their edges and at circles' centres included)."""

import numpy as np
import pytest

import nxtform.control.avoidance as avoidance
from nxtform.control.avoidance import NeighbourField, Obstacles, SafetyFilter
from nxtform.control.deadlock import pinned
from nxtform.geometry import Array


def same(a, b) -> bool:
    """Equal bit for bit, the sign of a zero and NaN included."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind not in "fc":
        return bool(np.array_equal(a, b))
    return bool(np.array_equal(a, b, equal_nan=True)
                and np.array_equal(np.signbit(a.real), np.signbit(b.real)))


smoothstep = avoidance._smoothstep


class GeneralNeighbourField(NeighbourField):
    """The neighbour field computed the general way every tick: the weights of every pair
    through their smoothsteps, every mask applied (the code before the shortcuts)."""

    def blend(
        self, poses: Array, theta: Array, weight: Array, speed: Array, active: Array
    ) -> tuple[Array, Array]:
        """`NeighbourField.blend` without its early exit and with every mask applied."""
        theta = np.asarray(theta, dtype=float)
        n = len(theta)
        if n != len(self.radius):
            raise ValueError(f"expected {len(self.radius)} robots, got {n}")
        p = avoidance._as_xy(poses)
        ok = np.asarray(active, dtype=bool) & np.isfinite(p).all(axis=1)
        pair = self._not_self & ok[:, None] & ok[None, :]
        if not pair.any():
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        z = np.where(ok, p[:, 0] + 1j * p[:, 1], 0.0)
        dz = z[None, :] - z[:, None]  # from i to j
        d = np.abs(dz)
        u = np.where(pair & (d > 1e-12), dz / np.where(d > 1e-12, d, 1.0), 1.0)
        e = d - self._orbit
        h = np.exp(1j * theta)
        speed = np.where(ok, np.asarray(speed, dtype=float), 0.0)
        vel_i = speed * h
        vel_j = speed * np.exp(1j * np.where(ok, p[:, 2], 0.0))
        vrel = vel_i[:, None] - vel_j[None, :]
        closing = (vrel * u.conj()).real
        v2 = (vrel * vrel.conj()).real
        t_star = np.where(v2 > 1e-12, (dz * vrel.conj()).real / np.maximum(v2, 1e-12), np.inf)
        miss = np.abs(dz - vrel * np.where(np.isfinite(t_star), t_star, 0.0))
        conflict = smoothstep((self._orbit + self.miss_band_m - miss) * (1.0 / self.miss_band_m))
        soon = smoothstep(2.0 - t_star * (2.0 / self.horizon_s))
        zh = u * h.conj()[:, None]  # real: cos(bearing of j from h); imag: h x u
        wgt = (
            smoothstep(1.0 - e * (1.0 / self.influence_m))
            * smoothstep(closing * (1.0 / self.closing_ref))
            * smoothstep(zh.real * (1.0 / self.release_band))
            * conflict
            * soon
            * pair
        )
        big = wgt.max(axis=1)
        if big.max() <= 0.0:
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        cross = (u * vrel.conj()).imag / (np.abs(vrel) + 1e-12)
        ccw_along_j = (-1j * u * vel_j.conj()[None, :]).real / (np.abs(vel_j)[None, :] + 1e-12)
        tie = np.where(ccw_along_j > self.ahead_sin, -1.0, 1.0)
        fresh = np.where(np.abs(cross) < self.ahead_sin, tie, np.sign(cross))
        prev = self.side
        renew = (prev * cross < -self.side_hysteresis) | (prev == 0.0)
        side = np.where(renew, fresh, prev) * (wgt > 0.0)
        self.side = side
        g = self.k * e
        orbit = u * ((g - 1j * side) / np.sqrt(1.0 + g * g))
        m = (wgt * wgt * orbit).sum(axis=1)
        blended = h * (1.0 + 1e-9 - big) + big * (m / (np.abs(m) + 1e-300))
        return np.arctan2(blended.imag, blended.real), np.maximum(weight, big)



def random_team(rng: np.random.Generator, n: int) -> tuple[Array, Array, Array, Array]:
    """Poses, headings, speeds and the active mask of a team crowded enough that pairs
    engage, with rare cases: coincident robots, robots standing, reversing, inactive, not
    seen (NaN pose), a NaN heading from the static field."""
    poses = np.column_stack([rng.uniform(0.0, 0.8, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    theta = poses[:, 2] + rng.normal(0.0, 0.6, n)
    speed = rng.choice([0.0, 0.1, 0.15, -0.1, 0.2, 0.01, -0.02], n)  # slow: t* late
    active = rng.uniform(size=n) > 0.1
    kind = rng.integers(0, 12, n)
    if n > 1:
        poses[kind == 1, :2] = poses[0, :2]  # on robot 0
    poses[kind == 2] = np.nan  # not seen
    theta[kind == 3] = np.nan
    poses[kind == 4, 2] = theta[kind == 4]  # heading already on the field's
    return poses, theta, speed, active


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 9])
def test_neighbour_field_shortcuts_equal_the_general_path(n):
    """Over ticks (the side carried from tick to tick), the field with its early exit and
    unmasked path gives the general path's headings, weights and sides bit for bit."""
    rng = np.random.default_rng(n)
    radius = rng.uniform(0.06, 0.1, n)
    fast, general = NeighbourField(radius), GeneralNeighbourField(radius)
    exits = 0
    for tick in range(400):
        poses, theta, speed, active = random_team(rng, n)
        if tick % 3 == 0:  # the usual tick: everyone flown and seen, spread out
            poses = np.column_stack([rng.uniform(0.0, 3.0, (n, 2)),
                                     rng.uniform(-np.pi, np.pi, n)])
            theta = poses[:, 2] + rng.normal(0.0, 0.3, n)
            active = np.ones(n, dtype=bool)
        if tick % 50 == 1 and n > 1:  # robot 0 creeps at robot 1 head-on: only t* is late
            poses[:2] = [[0.0, 0.0, 0.0], [0.4, 0.0, np.pi]]
            theta[0], speed[:2], active[:2] = 0.0, [0.02, 0.0], True
        weight = rng.choice([0.0, 0.3, 1.0], n)
        a = fast.blend(poses, theta, weight, speed, active)
        b = general.blend(poses, theta, weight, speed, active)
        assert same(a[0], b[0]) and same(a[1], b[1]) and same(fast.side, general.side), tick
        exits += bool(np.all(fast.side == 0.0))
    assert exits > 0 and (n == 1 or exits < 400)  # both ways taken


def test_safety_filter_shares_per_priority_equal_fresh_ones():
    """Shares kept from the last priority give the commands of a filter computing them."""
    rng = np.random.default_rng(3)
    n = 5
    radius = np.full(n, 0.08)
    kept, fresh = SafetyFilter(radius), SafetyFilter(radius)
    prio = rng.uniform(0.0, 1.0, n)
    for tick in range(300):
        if tick % 7 == 0:
            prio = rng.choice([0.0, 0.5, 1.0], n) if tick % 2 else rng.uniform(0.0, 1.0, n)
        poses = np.column_stack([rng.uniform(0.0, 0.6, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
        v, w = rng.uniform(-0.2, 0.2, n), rng.uniform(-2.0, 2.0, n)
        active = rng.uniform(size=n) > 0.1
        fresh._share_key = None  # computed afresh every tick
        a = kept.apply(poses, v, w, active, priority=prio)
        b = fresh.apply(poses, v, w, active, priority=prio.copy())
        assert all(same(x, y) for x, y in zip(a, b, strict=True)), tick


def test_pinned_equals_the_nearest_surface_rule():
    """`pinned` gives the verdict of `nearest`'s surface distances on random points, points
    inside rectangles, on their edges and corners, within 1e-12 of them, and at circles'
    centres, for small radii as well as a robot's."""
    rng = np.random.default_rng(5)
    circles = np.array([[0.5, 0.5, 0.05], [1.0, 0.2, 0.1], [1.5, 1.5, 0.03]])
    rects = np.array([[0.0, 0.0, 2.0, 0.02], [0.8, 0.8, 1.2, 1.0], [1.7, 0.3, 1.7, 0.9]])
    obs = Obstacles(circles, rects)
    pts = [rng.uniform(-0.2, 2.2, (400, 2)),
           rng.uniform([0.8, 0.8], [1.2, 1.0], (50, 2)),  # inside
           circles[:, :2],  # centres
           rects[:, :2], rects[:, 2:], rects[:, [0, 3]],  # corners
           np.column_stack([np.full(20, 0.8), rng.uniform(0.8, 1.0, 20)]),  # on an edge
           np.column_stack([np.full(20, 0.8 - 5e-13), rng.uniform(0.8, 1.0, 20)]),
           np.column_stack([np.full(20, 1.7), rng.uniform(0.3, 0.9, 20)])]
    for p in pts:
        for radius in (0.08, 0.01, 1e-6, 1e-9, 1e-12, 0.0, -0.01):
            want = obs.nearest(np.ascontiguousarray(p))[1].min(axis=1) < radius
            assert same(pinned(obs, p, radius), want), radius
    assert not pinned(Obstacles(None, None), pts[0], 0.08).any()
