"""The avoidance layer's faster forms give the plain ones' values bit for bit: the nearest-edge
rule in one add (against the four subtractions it replaces), one tick's nearest-point queries
shared between the obstacle field, the escape's cones and the safety filter (against each
computing its own), and a lone obstacle's side read without the cluster argmax (against the
argmax), on random points with the rare cases mixed in (inside boxes, on their edges, at
circles' centres, NaN, signed zeros)."""

import numpy as np
import pytest

from nxtform.control.avoidance import (
    NearestShare,
    ObstacleField,
    Obstacles,
    SafetyFilter,
    escape_cones,
)
from nxtform.geometry import Array

CIRCLES = np.array([[0.5, 0.5, 0.05], [1.0, 0.2, 0.1], [1.5, 1.5, 0.03]])
RECTS = np.array([[0.0, 0.0, 2.0, 0.02], [0.8, 0.8, 1.2, 1.0], [1.7, 0.3, 1.7, 0.9],
                  [-1.0, -1.0, 0.0, 3.0]])


def same(a, b) -> bool:
    """The same dtype, shape and bytes (NaN payloads, zero signs, complex parts included),
    element by element of tuples."""
    if isinstance(a, tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def points(rng: np.random.Generator, n: int) -> Array:
    """Poses (n, 3) over the obstacles, some inside boxes, on edges, at centres, NaN, -0."""
    p = np.column_stack([rng.uniform(-0.5, 2.2, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    kind = rng.integers(0, 8, n)
    p[kind == 1, :2] = CIRCLES[rng.integers(0, 3, (kind == 1).sum()), :2]
    p[kind == 2, :2] = rng.uniform([0.8, 0.8], [1.2, 1.0], ((kind == 2).sum(), 2))
    p[kind == 3, 0] = 1.7
    p[kind == 4, :2] = -0.0
    if rng.uniform() < 0.2:
        p[kind == 5] = np.nan
    return p


def inside_plainly(obs: Obstacles, xy: Array, z: Array, d: Array) -> tuple[Array, Array]:
    """`Obstacles._inside` as first written: the four depths by subtraction, stacked."""
    inside = d <= 1e-12
    u = z / np.where(inside, 1.0, d)
    p = xy[:, None, :2]
    lo, hi = obs.lo, obs.hi
    depth = np.stack([p[..., 0] - lo[..., 0], hi[..., 0] - p[..., 0],
                      p[..., 1] - lo[..., 1], hi[..., 1] - p[..., 1]], -1)
    out_dir = np.array([-1.0, 1.0, -1j, 1j])[np.argmin(depth, axis=-1)]
    u = np.where(inside, -out_dir, u)
    s = np.where(inside, -depth.min(axis=-1), d) - obs.rad
    return u, s


@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_nearest_edge_rule_in_one_add_equals_the_subtractions():
    rng = np.random.default_rng(11)
    obs = Obstacles(CIRCLES, RECTS)
    for _ in range(200):
        xy = points(rng, int(rng.integers(1, 30)))
        z = obs.offsets(xy)
        d = np.abs(z)
        assert same(obs._inside(xy, z, d), inside_plainly(obs, xy, z, d))


@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_shared_nearest_queries_equal_fresh_ones():
    """Field, escape (on a subset of rows) and filter in a tick's order, with the memo kept,
    give what each gives with the memo dropped before it; writing into the poses after a
    call changes nothing the next call reads."""
    rng = np.random.default_rng(12)
    n = 12
    radius = np.full(n, 0.09)
    share = NearestShare()  # kept's and guard's, as the avoidance stage shares one
    kept = ObstacleField(CIRCLES, RECTS, radius, nearest=share)
    fresh = ObstacleField(CIRCLES, RECTS, radius)
    guard, guard_fresh = SafetyFilter(radius, nearest=share), SafetyFilter(radius)
    for _ in range(150):
        poses = points(rng, n)
        theta = rng.uniform(-np.pi, np.pi, n)
        a = kept.blend(poses, theta)
        share.clear()
        assert same(a, fresh.blend(poses, theta))
        kept.blend(poses, theta)  # the memo of these poses again
        rows = np.nonzero(rng.uniform(size=n) < 0.5)[0]
        if len(rows):
            xy = np.nan_to_num(poses[rows, :2])
            args = (radius[rows] + 0.03, 0.02)
            got = escape_cones(kept.obstacles, xy, *args)
            share.clear()
            assert same(got, escape_cones(kept.obstacles, xy, *args))
            kept.blend(poses, theta)
        v, w = rng.uniform(-0.2, 0.2, n), rng.uniform(-2.0, 2.0, n)
        active = np.ones(n, dtype=bool)
        before = poses.copy()
        got = guard.apply(poses, v, w, active, CIRCLES, RECTS)
        share.clear()
        assert same(got, guard_fresh.apply(before, v, w, active, CIRCLES, RECTS))
        kept.blend(poses, theta)
        poses[:, :2] += 0.5  # written into after the calls: the memo keeps its own copy
        got = guard.apply(poses, v, w, active, CIRCLES, RECTS)
        share.clear()
        assert same(got, guard_fresh.apply(poses, v, w, active, CIRCLES, RECTS))


def test_lone_obstacles_sides_equal_the_cluster_argmax():
    """Obstacles each a cluster of their own: the shortcut's headings, weights and sides are
    the general cluster path's, over ticks (sides carried, flips and holds included)."""
    rng = np.random.default_rng(13)
    n = 10
    radius = np.full(n, 0.09)
    alone = ObstacleField(CIRCLES, RECTS, radius)
    general = ObstacleField(CIRCLES, RECTS, radius)
    assert alone._alone
    general._alone = False
    for tick in range(300):
        poses = points(rng, n)
        poses = np.where(np.isfinite(poses), poses, 0.3)
        theta = poses[:, 2] + rng.normal(0.0, 0.4, n)
        if tick % 40 == 7:
            robots = rng.uniform(size=n) < 0.3
            alone.flip(robots)
            general.flip(robots)
        a = alone.blend(poses, theta)
        b = general.blend(poses, theta)
        assert same(a, b), tick
        assert same(alone.side, general.side) and same(alone.cluster_side, general.cluster_side)
