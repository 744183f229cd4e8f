"""A robot wedged at a wall's corner (missions 191 and 197 of the hard sweep), on held time.

Two posts stand 0.24 m from the corner of a corridor's wall: too narrow for a robot (the
safety filter needs 2 x 0.12 m, the field's orbits 2 x 0.14 m). A robot below them whose slot
is in the corridor was routed round the wall's corner straight through that gap (the route
saw walls only) and the filter held it there, its turn flipping sign tick after tick between
the bias away from the post and the bias away from the wall: 0.45 m from its slot for the
last 50 s of the mission. Now the posts close the gap for routing (`route.closing_posts`),
a robot already in it is sent back out the way it came, and a held robot whose own heading
leads away from what holds it keeps its turn (docs/control.md, 5a').
"""

import math

import numpy as np
import pytest
from closed_loop import flight_tick

from nxtform.config import ArenaConfig, CircleObstacle, RectObstacle
from nxtform.control.avoidance import SafetyFilter, obstacle_clearance
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import WaypointPath
from nxtform.control.route import WallRoutes, closing_posts
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.supervisor import Supervisor

R = 0.09
DT = 1.0 / 30.0
# Mission 191's corridor and posts.
WALLS = (RectObstacle(3.102, 0.0, 3.459, 1.434), RectObstacle(3.102, 1.978, 3.459, 3.0))
POSTS = (CircleObstacle(2.731, 1.402, 0.066), CircleObstacle(2.791, 1.328, 0.073))
ARENA = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=POSTS, walls=WALLS)
WEDGED = (2.98, 1.28, 1.5)  # in the gap between the lower post and the wall, facing up it
BELOW = (2.95, 1.10, 1.5)  # below the gap, its slot straight up through it


def fly(start, seconds=40.0, route_gap_m=None, leaving_turn=True, escape=True,
        toward_field=True, aligned_after=30):
    """One robot on a slot that ends in the corridor's mouth, (3.2, 1.706), flown as a
    Flight tick does (supervisor references -> law -> avoidance field -> saturation -> safety
    filter) on held time. Its distance to the slot each tick, its closest clearance to the
    posts and walls, and how often its turn rate changed sign while it was held."""
    path = WaypointPath([(3.0, 1.706), (3.2, 1.706)], 0.087)
    one = {"column": FormationSpec("column", "column", spacing_m=0.3)}
    sup = Supervisor(path, one, "column", 1, ARENA, robot_radius=R, route_gap_m=route_gap_m)
    stage = AvoidanceStage(np.full(1, R), ARENA, 3.0, escape=escape, aligned_after=aligned_after)
    stage.safety.leaving_turn = leaving_turn
    stage.safety.toward_field = toward_field
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(1, 0.028), np.full(1, 0.12))
    pose = np.array([start], dtype=float)
    valid = np.ones(1, dtype=bool)
    err, clear, flips, last = [], np.inf, 0, 0.0
    for k in range(int(seconds / DT)):
        t = k * DT
        pose, w, held = flight_tick(sup, ctrl, stage, bases, pose, valid, t, DT)
        if held[0]:
            flips += int(np.sign(w[0]) * last < 0.0)
            last = float(np.sign(w[0]))
        err.append(float(np.hypot(*(pose[0, :2] - sup.slots(t)[0, :2]))))
        clear = min(clear, float(obstacle_clearance(pose[:, :2], ARENA.circles_array(),
                                                    ARENA.walls_array()).min()))
    return np.array(err), clear, flips


def test_the_posts_close_the_gap_to_the_wall_for_routing():
    posts, walls = ARENA.circles_array(), ARENA.walls_array()
    boxes = closing_posts(walls, posts, 2 * (R + 0.05))
    assert len(boxes) == 2  # the lower post closes it, the upper one is chained to it
    assert np.all(boxes[:, 2] == pytest.approx(3.102))  # both stretched to the wall's face
    assert len(closing_posts(walls, posts, 0.2)) == 0  # a 0.24 m gap is open at 0.2
    bounds = np.array([0.0, 0.0, 4.0, 3.0])
    slot = np.array([3.2, 1.706])
    walls_only = WallRoutes(walls, bounds, R)
    closed = WallRoutes(walls, bounds, R, posts=posts, gap_m=2 * (R + 0.05))
    below = np.array(BELOW[:2])
    # The wall alone routes the robot straight up through the gap, to the corner above it.
    above = walls_only.first_corner(below, slot)
    assert above is not None and above.tolist() == pytest.approx([3.102 - R - 0.12,
                                                                   1.434 + R + 0.12])
    corner = closed.first_corner(below, slot)
    assert closed.blocked(below[None], slot[None])[0] and corner is not None
    assert corner[0] < 2.731 - 0.066 - R  # round the posts' far side, west of them
    # A robot in the gap is sent back out of it, straight down, the way it came.
    way_out = closed.first_corner(np.array(WEDGED[:2]), slot)
    assert way_out is not None and way_out[0] == pytest.approx(WEDGED[0])
    assert way_out[1] < WEDGED[1] - 0.1


def test_a_held_robot_whose_heading_leads_away_keeps_its_turn():
    """At the filter's distance from a post ahead, driving on: biased to its right as
    before, unless the heading it steers for leads away from the post (it is turning to
    leave): then its own turn (left, toward that heading) stands. Turning slower than the
    bias, it is biased toward that heading (the post stands; tests/runtime/
    test_pocket_turn.py), and to its right with that rule off."""
    f = SafetyFilter(np.full(1, R))
    pose = np.array([[0.0, 0.0, 0.0]])
    circle = np.array([[0.12 + 0.05, 0.0, 0.05]])  # surface 0.12 ahead: room 0
    args = (pose, np.full(1, 0.1), np.full(1, 3.0), np.ones(1, bool), circle)
    _, w_into, held = f.apply(*args, heading=np.zeros(1))  # it wants to go through the post
    assert held[0] and w_into[0] == pytest.approx(-1.5)
    _, w_away, held = f.apply(*args, heading=np.full(1, 0.6 * math.pi))  # it wants out
    assert held[0] and w_away[0] == pytest.approx(3.0)
    _, w_old, _ = f.apply(*args)  # no heading known: the bias, as before
    assert w_old[0] == pytest.approx(-1.5)
    slow = (pose, np.full(1, 0.1), np.full(1, 0.5), np.ones(1, bool), circle)
    _, w_slow, _ = f.apply(*slow, heading=np.full(1, 0.6 * math.pi))  # turning slower
    assert w_slow[0] == pytest.approx(1.5)
    f.toward_field = False
    _, w_slow, _ = f.apply(*slow, heading=np.full(1, 0.6 * math.pi))
    assert w_slow[0] == pytest.approx(-1.5)


@pytest.mark.parametrize("start", [WEDGED, BELOW])
def test_a_robot_at_the_wall_corner_is_not_left_wedged(start):
    err, clear, _ = fly(start)
    assert clear >= R + 0.03 - 1e-9  # the filter's margin to the posts and the wall
    assert err[-150:].max() < 0.02  # on its slot for the last 5 s


def test_without_either_part_the_wedged_robot_stays_in_the_gap():
    """The test above is not vacuous, and both parts are needed. With the gap closed for
    routing but every held robot biased to its right, the robot sent out of the gap never
    turns round: pinned between the post and the wall its turn flips sign on most of its 1200
    ticks, the missions' symptom. With the filter's rules but the route seeing walls only, its
    route still runs through the gap. (The stage's escape for cornered robots, which gets it
    out of the gap's narrow cone by itself, is off here: it is tested in
    test_gap_standoff.py.) Either of the filter's rules turns it round: a held robot leaving
    keeps its own turn, and one held by what stands is biased toward the heading it steers
    for (test_pocket_turn.py), which here is the same turn. And the speed once aligned, for a
    robot held a second (AvoidanceStage's `aligned_after`), gets it out even with the route
    seeing walls only: it drives along the field's turn instead of crawling through it."""
    err, _, flips = fly(WEDGED, leaving_turn=False, escape=False, toward_field=False)
    assert err[-1] > 0.3 and flips > 900
    err, _, _ = fly(WEDGED, leaving_turn=False, escape=False)
    assert err[-150:].max() < 0.02
    err, _, _ = fly(WEDGED, route_gap_m=0.0, escape=False, aligned_after=None)
    assert err[-1] > 0.3
    err, _, _ = fly(WEDGED, route_gap_m=0.0, escape=False)
    assert err[-150:].max() < 0.02
