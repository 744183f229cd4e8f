"""Routes round walls: where a robot whose slot is behind a wall heads first.

The tracking law and the avoidance field steer a robot straight at its reference; a wall
between the two holds it at the wall's face (the field's push and the law's pull cancel),
however long the passage beside it is open. `WallRoutes` gives such a robot the first corner
of the shortest path round the walls (docs/control.md, "Routes round walls"): a visibility
graph over the walls' corners, each pushed out diagonally by a robot's radius and
`corner_m`, inside the arena. A segment is blocked when it passes closer than a robot's
radius to a wall. Only blocked robots are routed (usually none); the test for all robots is
one numpy pass over robots x walls.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from nxtform.control.avoidance import obstacle_clusters
from nxtform.geometry import Array


def segments_hit(starts: Array, ends: Array, rects: Array) -> Array:
    """Whether each segment `starts[i] -> ends[i]` `(n, 2)` meets any rectangle `(R, 4)`
    (x_min, y_min, x_max, y_max), by the slab test: `(n,)` bool."""
    if len(rects) == 0 or len(starts) == 0:
        return np.zeros(len(starts), dtype=bool)
    if len(starts) * len(rects) <= SMALL_PAIRS:
        return _small_segments_hit(starts, ends, rects)
    p = starts[:, None, :]
    d = (ends - starts)[:, None, :]
    lo, hi = rects[None, :, :2], rects[None, :, 2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - p) * inv, (hi - p) * inv
    flat = d == 0.0  # parallel to a slab: inside it or never
    inside = (p >= lo) & (p <= hi)
    t_near = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_far = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    enter = np.maximum(t_near.max(axis=-1), 0.0)
    leave = np.minimum(t_far.min(axis=-1), 1.0)
    return (enter <= leave).any(axis=1)


# Up to this many segment-rectangle pairs `segments_hit` runs `_small_segments_hit` (Python
# floats, no numpy call): the supervisor tests every robot's way to its reference each tick
# (CPU time, the corridor's 3 boxes: 12 against 50 us at 4 robots, 71 against 81 at 50, the
# two even near 70).
SMALL_PAIRS = 160


def _small_segments_hit(starts: Array, ends: Array, rects: Array) -> Array:
    """`segments_hit` for a few pairs: the same slab test on Python floats, each value the
    numpy path's (the same IEEE operations in the same order; a NaN, which numpy's min and
    max carry to a miss, is a miss here too), so the verdicts are the same
    (tests/control/test_small_segments_hit.py)."""
    boxes = rects.tolist()
    hits = [_hits_any(px, py, ex - px, ey - py, boxes)
            for (px, py), (ex, ey) in zip(starts.tolist(), ends.tolist(), strict=True)]
    return np.array(hits, dtype=bool)


def _hits_any(px: float, py: float, dx: float, dy: float, boxes: list[list[float]]) -> bool:
    """Whether the segment from (px, py) by (dx, dy) meets any of `boxes` (x_min, y_min,
    x_max, y_max): per axis the entry and exit parameters, a slab parallel to the segment
    met everywhere or nowhere, then the entry past 0 against the exit before 1."""
    ix = 1.0 / dx if dx != 0.0 else 0.0
    iy = 1.0 / dy if dy != 0.0 else 0.0
    for x0, y0, x1, y1 in boxes:
        if dx == 0.0:
            if not x0 <= px <= x1:
                continue
            xn, xf = -math.inf, math.inf
        else:
            a, b = (x0 - px) * ix, (x1 - px) * ix
            if a < b:
                xn, xf = a, b
            elif a >= b:
                xn, xf = b, a
            else:
                continue  # a NaN: numpy's min and max give NaN, and NaN <= is False
        if dy == 0.0:
            if not y0 <= py <= y1:
                continue
            yn, yf = -math.inf, math.inf
        else:
            a, b = (y0 - py) * iy, (y1 - py) * iy
            if a < b:
                yn, yf = a, b
            elif a >= b:
                yn, yf = b, a
            else:
                continue
        enter = xn if xn > yn else yn
        leave = xf if xf < yf else yf
        if (enter if enter > 0.0 else 0.0) <= (leave if leave < 1.0 else 1.0):
            return True
    return False


def closing_posts(walls: Array, posts: Array, gap_m: float) -> Array:
    """Boxes `(K, 4)` that close the gaps a robot cannot pass between a wall and a post.

    A post whose surface is closer than `gap_m` to a wall, and every post chained to such a
    post by gaps under `gap_m` (`obstacle_clusters`), is part of the wall for routing: its
    bounding box, stretched to the nearest point of the nearest wall, so that no straight
    way runs through the gap. Without it the way round a wall's corner was laid between the
    corner and a post 0.24 m from it, where the safety filter held the robot for good
    (missions 191 and 197 of the hard sweep).
    """
    walls = np.asarray(walls, dtype=float).reshape(-1, 4)
    posts = np.asarray(posts, dtype=float).reshape(-1, 3)
    if len(walls) == 0 or len(posts) == 0:
        return np.zeros((0, 4))
    c = posts[:, None, :2]
    near = np.minimum(np.maximum(c, walls[None, :, :2]), walls[None, :, 2:])  # (M, W, 2)
    gap = np.hypot(*(near - c).transpose(2, 0, 1)) - posts[:, 2:3]
    w = gap.argmin(axis=1)
    point = near[np.arange(len(posts)), w]
    label = obstacle_clusters(posts, gap_m)
    touching = gap.min(axis=1) < gap_m
    closing = np.isin(label, label[touching])
    r = posts[:, 2:3]
    boxes = np.column_stack([np.minimum(posts[:, :2] - r, point),
                             np.maximum(posts[:, :2] + r, point)])
    return boxes[closing]


class WallRoutes:
    """The walls of an arena, grown by a robot's radius, and the corners to route by.

    `posts` (M, 3) with `gap_m`: the posts that close a gap to a wall too narrow for a robot
    (`closing_posts`) count as walls too.
    """

    def __init__(self, walls: Array, bounds: Array, radius: float, corner_m: float = 0.12,
                 posts: Array | None = None, gap_m: float = 0.0) -> None:
        walls = np.asarray(walls, dtype=float).reshape(-1, 4)
        if posts is not None and gap_m > 0.0:
            walls = np.concatenate([walls, closing_posts(walls, posts, gap_m)])
        self.grown = walls + np.array([-radius, -radius, radius, radius])
        q = radius + corner_m
        corners = np.concatenate([
            np.column_stack([walls[:, 0] - q, walls[:, 1] - q]),
            np.column_stack([walls[:, 2] + q, walls[:, 1] - q]),
            np.column_stack([walls[:, 0] - q, walls[:, 3] + q]),
            np.column_stack([walls[:, 2] + q, walls[:, 3] + q]),
        ]).reshape(-1, 2)
        x0, y0, x1, y1 = np.asarray(bounds, dtype=float)
        self.bounds = (float(x0 + radius), float(y0 + radius), float(x1 - radius),
                       float(y1 - radius))
        inside = ((corners[:, 0] > x0 + radius) & (corners[:, 0] < x1 - radius)
                  & (corners[:, 1] > y0 + radius) & (corners[:, 1] < y1 - radius))
        if len(self.grown):
            in_wall = ((corners[:, None, 0] > self.grown[None, :, 0])
                       & (corners[:, None, 0] < self.grown[None, :, 2])
                       & (corners[:, None, 1] > self.grown[None, :, 1])
                       & (corners[:, None, 1] < self.grown[None, :, 3])).any(axis=1)
            inside &= ~in_wall
        self.corners = corners[inside]
        m = len(self.corners)
        a, b = np.triu_indices(m, 1)
        seen = ~segments_hit(self.corners[a], self.corners[b], self.grown)
        self._dist = np.full((m, m), np.inf)
        length = np.hypot(*(self.corners[a] - self.corners[b]).T)
        self._dist[a[seen], b[seen]] = length[seen]
        self._dist[b[seen], a[seen]] = length[seen]

    @property
    def any(self) -> bool:
        return len(self.grown) > 0

    def blocked(self, starts: Array, ends: Array) -> Array:
        """Which robots at `starts` `(n, 2)` cannot drive straight to `ends` `(n, 2)`."""
        return segments_hit(np.asarray(starts, dtype=float), np.asarray(ends, dtype=float),
                            self.grown)

    def first_corner(self, start: Array, end: Array) -> Array | None:
        """The first corner `(2,)` of the shortest path round the walls from `start` to
        `end`, or None when there is none (the end is in a wall, or walled in)."""
        m = len(self.corners)
        if m == 0:
            return None
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        if self._inside(start[None]).any():
            return self._way_out(start)
        from_start = ~segments_hit(np.repeat(start[None], m, 0), self.corners, self.grown)
        to_end = ~segments_hit(self.corners, np.repeat(end[None], m, 0), self.grown)
        d_start = np.where(from_start, np.hypot(*(self.corners - start).T), np.inf)
        d_end = np.where(to_end, np.hypot(*(self.corners - end).T), np.inf)
        return _dijkstra_first(self._dist, d_start, d_end, self.corners)


    def _inside(self, pts: Array) -> Array:
        """`(n, R)`: which grown walls each point `(n, 2)` is strictly inside."""
        return ((pts[:, None, :] > self.grown[None, :, :2])
                & (pts[:, None, :] < self.grown[None, :, 2:])).all(axis=2)

    def _way_out(self, start: Array) -> Array | None:
        """For a robot within a radius of a wall or a closing post's box (a robot in the gap
        the box closes): the nearest point just outside the boxes it is in, through one of
        their four faces, that is in no other box and inside the arena; None if there is
        none. Routed from there on the next ticks, it goes back out the way it came in."""
        boxes = self.grown[self._inside(start[None])[0]]
        eps = 1e-6
        x, y = start
        exits = np.concatenate([
            np.column_stack([boxes[:, 0] - eps, np.full(len(boxes), y)]),
            np.column_stack([boxes[:, 2] + eps, np.full(len(boxes), y)]),
            np.column_stack([np.full(len(boxes), x), boxes[:, 1] - eps]),
            np.column_stack([np.full(len(boxes), x), boxes[:, 3] + eps]),
        ])
        x0, y0, x1, y1 = self.bounds
        ok = (~self._inside(exits).any(axis=1) & (exits[:, 0] > x0) & (exits[:, 0] < x1)
              & (exits[:, 1] > y0) & (exits[:, 1] < y1))
        if not ok.any():
            return None
        d = np.where(ok, np.hypot(*(exits - start).T), np.inf)
        return exits[int(d.argmin())].copy()


def _dijkstra_first(dist: Array, d_start: Array, d_end: Array, corners: Array
                    ) -> Array | None:
    """Dijkstra from a start that reaches corner j at `d_start[j]`, to an end reached from
    corner j at `d_end[j]`; the first corner of the shortest path, or None. A Python loop over
    a handful of corners (four per wall), run only for a robot with a wall in its way."""
    m = len(corners)
    best = d_start.copy()
    first = np.arange(m)
    done = np.zeros(m, dtype=bool)
    heap = [(float(best[j]), j) for j in range(m) if np.isfinite(best[j])]
    heapq.heapify(heap)
    goal, goal_first = np.inf, -1
    while heap:
        d, j = heapq.heappop(heap)
        if done[j] or d >= goal:
            continue
        done[j] = True
        if d + d_end[j] < goal:
            goal, goal_first = d + d_end[j], int(first[j])
        step = d + dist[j]
        better = (step < best) & ~done
        for k in np.nonzero(better)[0]:
            best[k], first[k] = step[k], first[j]
            heapq.heappush(heap, (float(step[k]), int(k)))
    return None if goal_first < 0 else corners[goal_first].copy()
