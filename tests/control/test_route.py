"""Routes round walls: the blocked test and the first corner of the shortest way round."""

from __future__ import annotations

import numpy as np

from nxtform.control.route import WallRoutes, segments_hit

R = 0.09
BOUNDS = np.array([0.0, 0.0, 4.0, 3.0])
# a wall across the arena at x 2.0-2.3 with a passage at y 1.3-1.7 (two rectangles)
WALLS = np.array([[2.0, 0.0, 2.3, 1.3], [2.0, 1.7, 2.3, 3.0]])


def test_segments_hit_by_the_slab_test() -> None:
    rect = np.array([[1.0, 1.0, 2.0, 2.0]])
    starts = np.array([[0.0, 1.5], [0.0, 0.5], [1.5, 1.5], [0.0, 2.0], [3.0, 3.0]])
    ends = np.array([[3.0, 1.5], [3.0, 0.5], [1.6, 1.6], [3.0, 2.0], [3.0, 0.0]])
    assert segments_hit(starts, ends, rect).tolist() == [True, False, True, True, False]


def test_a_robot_at_the_wall_face_is_routed_through_the_passage() -> None:
    routes = WallRoutes(WALLS, BOUNDS, R)
    robot, slot = np.array([1.85, 0.9]), np.array([3.0, 0.9])  # slot behind the lower wall
    assert routes.blocked(robot[None], slot[None]).tolist() == [True]
    corner = routes.first_corner(robot, slot)
    assert corner is not None
    # the passage's near mouth: r + 0.12 left of the wall, between its two sides
    assert abs(corner[0] - 1.79) < 1e-9 and 1.3 + R < corner[1] < 1.7 - R
    # from there the far mouth is next, and then the slot is in sight
    far = routes.first_corner(corner, slot)
    assert far is not None and abs(far[0] - 2.51) < 1e-9 and 1.3 + R < far[1] < 1.7 - R
    assert not routes.blocked(far[None], slot[None])[0]


def test_in_sight_is_not_blocked_and_a_walled_in_end_has_no_route() -> None:
    routes = WallRoutes(WALLS, BOUNDS, R)
    assert not routes.blocked(np.array([[1.0, 1.5]]), np.array([[3.5, 1.5]]))[0]
    closed = WallRoutes(np.array([[2.0, 0.0, 2.3, 3.0]]), BOUNDS, R)  # no passage at all
    assert closed.first_corner(np.array([1.0, 1.5]), np.array([3.0, 1.5])) is None
