"""Start poses of a dry run: inside the arena, off obstacles and apart, even when the starting
slots are not (issue 14: robots were put down by their slots beyond the arena's edge)."""

from __future__ import annotations

import numpy as np

from nxtform.config import ArenaConfig, CircleObstacle
from nxtform.geometry import surface_clearance
from nxtform.scenario.placement import CLEARANCE_M, GAP_M, place_near_slots

R = 0.09


def _arena(obstacles=()) -> ArenaConfig:
    return ArenaConfig(x_min=0.0, y_min=0.0, x_max=4.0, y_max=3.0, obstacles=tuple(obstacles))


def _check(poses: np.ndarray, arena: ArenaConfig) -> None:
    xy = poses[:, :2]
    inside = ((xy[:, 0] >= R) & (xy[:, 0] <= 4.0 - R) & (xy[:, 1] >= R) & (xy[:, 1] <= 3.0 - R))
    assert inside.all(), xy
    gap = surface_clearance(xy, arena.circles_array(), arena.walls_and_edges_array())
    assert (gap > R + CLEARANCE_M - 1e-9).all(), gap
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1)) + np.eye(len(xy)) * 9
    assert d.min() >= 2 * R + GAP_M - 1e-9


def test_slots_beyond_the_edge_start_inside_the_arena() -> None:
    # a row abreast at the bottom edge: three of its five slots are below y = 0
    refs = np.array([[2.0, y, 0.0, 0.0, 0.0] for y in (0.5, 0.2, -0.1, -0.4, -0.7)])
    for seed in range(5):
        poses = place_near_slots(refs, _arena(), R, seed)
        _check(poses, _arena())
    # the ones whose slots are inside stay near them (a few cm)
    assert np.hypot(*(poses[:2, :2] - refs[:2, :2]).T).max() <= 0.08 * np.sqrt(2) + 1e-9


def test_slots_in_the_arena_keep_the_seeded_draw() -> None:
    refs = np.array([[2.0, 1.5 + 0.3 * k, 0.0, 0.0, 0.0] for k in range(4)])
    a = place_near_slots(refs, _arena(), R, 3)
    b = place_near_slots(refs, _arena(), R, 3)
    assert (a == b).all()
    assert np.abs(a[:, :2] - refs[:, :2]).max() <= 0.08
    _check(a, _arena())


def test_a_post_on_a_slot_moves_its_robot_beside_it() -> None:
    arena = _arena([CircleObstacle(x=2.0, y=1.5, radius=0.1)])
    refs = np.array([[2.0, 1.5, 0.0, 0.0, 0.0], [1.7, 1.5, 0.0, 0.0, 0.0]])
    _check(place_near_slots(refs, arena, R, 0), arena)
