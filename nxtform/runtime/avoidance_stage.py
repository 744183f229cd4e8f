"""The avoidance stage of a tick: obstacles bend the field, a safety filter guards distances.

It keeps nxtform's map of obstacles (the arena's circles and walls, obstacles added during a
mission, and robots that were lost, at their last known position) and rebuilds the obstacle
field only when that map changes, so the field's per-pair choice of side is kept while nothing
moves on the map.
"""

from __future__ import annotations

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.avoidance import ObstacleField, SafetyFilter, steer_to_heading
from nxtform.control.tracking import ControlOutput
from nxtform.geometry import Array


class AvoidanceStage:
    """Obstacle field + safety filter for N robots of radii `radius`."""

    def __init__(
        self,
        radius: Array,
        arena: ArenaConfig | None,
        k_theta: float,
        margin_m: float = 0.05,
        d_margin_m: float = 0.03,
    ) -> None:
        self.radius = np.asarray(radius, dtype=float)
        self.k_theta = k_theta
        self.margin_m = margin_m
        self.circles = arena.circles_array() if arena is not None else np.zeros((0, 3))
        self.walls = arena.walls_array() if arena is not None else np.zeros((0, 4))
        if arena is not None:
            # The arena's edges are walls too: a detour must not take a robot off the floor
            # (or out of the camera's view).
            x0, y0, x1, y1 = arena.x_min, arena.y_min, arena.x_max, arena.y_max
            edges = [(x0 - 1, y0 - 1, x1 + 1, y0), (x0 - 1, y1, x1 + 1, y1 + 1),
                     (x0 - 1, y0, x0, y1), (x1, y0, x1 + 1, y1)]
            self.walls = np.vstack([self.walls, np.array(edges)])
        self.safety = SafetyFilter(self.radius, d_margin=d_margin_m)
        self._field: ObstacleField | None = None
        self._field_key: bytes | None = None

    def add_obstacle(self, x: float, y: float, r: float) -> None:
        self.circles = np.vstack([self.circles, [x, y, r]])

    def _map(self, poses: Array, active: Array) -> Array:
        """Circles of the map plus inactive robots as circles at their poses."""
        lost = ~active
        robots = np.column_stack([poses[lost, 0], poses[lost, 1], self.radius[lost]])
        return np.vstack([self.circles, robots])

    def steer(self, poses: Array, out: ControlOutput, active: Array) -> tuple[Array, Array]:
        """(v, w) with each robot's heading bent around obstacles near it."""
        circles = self._map(poses, active)
        if len(circles) == 0 and len(self.walls) == 0:
            return out.v, out.w
        key = np.round(circles, 3).tobytes() + self.walls.tobytes()
        if key != self._field_key:
            self._field = ObstacleField(circles, self.walls, self.radius, margin_m=self.margin_m)
            self._field_key = key
        assert self._field is not None
        theta_d = poses[:, 2] - out.e_theta
        theta_new, weight = self._field.blend(poses, theta_d)
        return steer_to_heading(out, poses, theta_new, weight, self.k_theta)

    def guard(
        self, poses: Array, v: Array, w: Array, active: Array, priority: Array | None = None
    ) -> tuple[Array, Array, Array]:
        """Safety filter: no pair closer than r_i + r_j + margin, no robot into an obstacle."""
        return self.safety.apply(poses, v, w, active, self.circles, self.walls, priority)
