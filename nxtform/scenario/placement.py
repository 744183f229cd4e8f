"""Where a person puts the robots before a dry run: near their slots, apart, off every obstacle.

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
    raise UsageError(
        "cannot place the robots near their starting slots: an obstacle or wall is in the way "
        "of the formation at t = 0 (move the obstacle, or start the path elsewhere)"
    )


def place_near_slots(refs0: np.ndarray, arena: ArenaConfig, robot_radius_m: float,
                     seed: int) -> np.ndarray:
    """The start poses of a dry run: `start_poses` drawn from `seed`, kept two robot radii plus
    GAP_M apart and off the arena's posts and walls."""
    circles, walls = arena.circles_array(), arena.walls_array()
    clearance = 2 * robot_radius_m
    return start_poses(refs0, np.random.default_rng(seed), clearance + GAP_M,
                       clearance=lambda xy: surface_clearance(xy, circles, walls),
                       radius_m=robot_radius_m)
