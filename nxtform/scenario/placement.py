"""Where a person puts the robots before a dry run: near their slots, apart, off every obstacle,
and on the floor: a slot beyond the arena's edge (a wide formation at the start of a path near
it) gets its robot at the nearest free spot inside, never off the arena.

One function for every dry run (the in-process `--sim direct` run, the world process, the
random missions of `tools/scenarios.py`), so that the same seed starts the same robots at the
same poses whichever way the mission is flown.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.formation import min_slot_distance
from nxtform.errors import UsageError
from nxtform.geometry import surface_clearance

SPREAD_M = 0.08  # how far from its slot a robot is put, at most, in x and in y
HEADING_SPREAD = math.radians(25)
GAP_M = 0.02  # centre distance beyond two robot radii
CLEARANCE_M = 0.03  # from an obstacle's surface, beyond the robot's radius


def start_poses(
    refs: np.ndarray,
    rng: np.random.Generator,
    min_gap_m: float,
    spread_m: float = SPREAD_M,
    clearance: Callable[[np.ndarray], np.ndarray] | None = None,
    radius_m: float = 0.09,
) -> np.ndarray:
    """Robots placed by hand near their slots: a few cm off, heading within 25 degrees, never
    closer than `min_gap_m` centre to centre and never on an obstacle (a person would not place
    them touching). `clearance(xy)` gives the distance to the nearest obstacle surface."""
    n = len(refs)
    for _ in range(200):
        out = refs[:, :3].copy()
        out[:, :2] += rng.uniform(-spread_m, spread_m, (n, 2))
        out[:, 2] += rng.uniform(-HEADING_SPREAD, HEADING_SPREAD, n)
        free = clearance is None or bool((clearance(out[:, :2]) > radius_m + CLEARANCE_M).all())
        if min_slot_distance(out[:, :2]) >= min_gap_m and free:
            return out
    if clearance is not None:
        out = nearest_free(refs, min_gap_m, clearance, radius_m)
        if out is not None:
            return out
    raise UsageError(
        "cannot place the robots near their starting slots: an obstacle or wall is in the way "
        "of the formation at t = 0 (move the obstacle, or start the path elsewhere)"
    )


def nearest_free(refs: np.ndarray, min_gap_m: float, clearance: Callable[[np.ndarray],
                 np.ndarray], radius_m: float, step_m: float = 0.02, reach_m: float = 1.5
                 ) -> np.ndarray | None:
    """Robots put one by one, in slot order, at the free point nearest their slot on a grid
    `step_m` fine (clear of obstacles and walls, `min_gap_m` from those put before), heading
    as the slot: where the slots themselves are blocked or off the floor. None if a robot
    has no such point within `reach_m`."""
    k = np.arange(-reach_m, reach_m + step_m / 2, step_m)
    grid = np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2)
    grid = grid[np.argsort(np.hypot(grid[:, 0], grid[:, 1]), kind="stable")]
    out = refs[:, :3].copy()
    placed: list[np.ndarray] = []
    for i in range(len(refs)):  # a handful of robots, once before a dry run
        pts = refs[i, :2] + grid
        ok = clearance(pts) > radius_m + CLEARANCE_M
        if placed:
            ok &= np.hypot(*(pts[:, None, :] - np.array(placed)[None]).transpose(2, 0, 1)
                           ).min(axis=1) >= min_gap_m
        if not ok.any():
            return None
        out[i, :2] = pts[int(np.argmax(ok))]
        placed.append(out[i, :2])
    return out


def place_near_slots(refs0: np.ndarray, arena: ArenaConfig, robot_radius_m: float,
                     seed: int) -> np.ndarray:
    """The start poses of a dry run: `start_poses` drawn from `seed`, kept two robot radii plus
    GAP_M apart, off the arena's posts and walls and inside its edges (as walls)."""
    circles, walls = arena.circles_array(), arena.walls_array()
    x0, y0, x1, y1 = arena.x_min, arena.y_min, arena.x_max, arena.y_max

    def clearance(xy: np.ndarray) -> np.ndarray:
        """Distance to the nearest surface or arena edge (negative off the arena)."""
        edge = np.minimum(np.minimum(xy[:, 0] - x0, x1 - xy[:, 0]),
                          np.minimum(xy[:, 1] - y0, y1 - xy[:, 1]))
        return np.minimum(surface_clearance(xy, circles, walls), edge)

    return start_poses(refs0, np.random.default_rng(seed), 2 * robot_radius_m + GAP_M,
                       clearance=clearance, radius_m=robot_radius_m)
