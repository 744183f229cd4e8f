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

import numpy as np

from nxtform.geometry import Array


def segments_hit(starts: Array, ends: Array, rects: Array) -> Array:
    """Whether each segment `starts[i] -> ends[i]` `(n, 2)` meets any rectangle `(R, 4)`
    (x_min, y_min, x_max, y_max), by the slab test: `(n,)` bool."""
    if len(rects) == 0 or len(starts) == 0:
        return np.zeros(len(starts), dtype=bool)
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


class WallRoutes:
    """The walls of an arena, grown by a robot's radius, and the corners to route by."""

    def __init__(self, walls: Array, bounds: Array, radius: float, corner_m: float = 0.12
                 ) -> None:
        walls = np.asarray(walls, dtype=float).reshape(-1, 4)
        self.grown = walls + np.array([-radius, -radius, radius, radius])
        q = radius + corner_m
        corners = np.concatenate([
            np.column_stack([walls[:, 0] - q, walls[:, 1] - q]),
            np.column_stack([walls[:, 2] + q, walls[:, 1] - q]),
            np.column_stack([walls[:, 0] - q, walls[:, 3] + q]),
            np.column_stack([walls[:, 2] + q, walls[:, 3] + q]),
        ]).reshape(-1, 2)
        x0, y0, x1, y1 = np.asarray(bounds, dtype=float)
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
        from_start = ~segments_hit(np.repeat(start[None], m, 0), self.corners, self.grown)
        to_end = ~segments_hit(self.corners, np.repeat(end[None], m, 0), self.grown)
        d_start = np.where(from_start, np.hypot(*(self.corners - start).T), np.inf)
        d_end = np.where(to_end, np.hypot(*(self.corners - end).T), np.inf)
        return _dijkstra_first(self._dist, d_start, d_end, self.corners)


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
