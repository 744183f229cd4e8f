"""A robot in the pocket between a post and a lost robot (plain mission 27), on held time.

At 24.6 s of mission 27 r1 is lost 0.21 m from the post at (2.953, 0.807), surface to
surface: one cluster for the field, bridged. r2 stands in the notch between them, facing the
lost robot at the filter's distance, r3 beside it; its slot runs off to the north-west. The
field sends it round under the lost robot (clockwise round the cluster, heading -1.93 rad),
a turn of +4.5 rad/s across the lost robot's bearing. The filter held it and turned it the
other way, to its right, away from the lost robot; the speed `steer_to_heading` gives comes
back at 90 degrees of heading error, so the next tick nothing was held and the field's turn
went through: the turn flipped sign every other tick for 4 s while the robot stood. Now a
robot held by a constraint that stands is biased toward the heading it steers for when that
heading closes on the constraint less than its travel does (docs/control.md, 5c).
"""

import math

import numpy as np
import pytest
from closed_loop import flight_tick

from nxtform.config import ArenaConfig, CircleObstacle
from nxtform.control.avoidance import SafetyFilter, obstacle_clearance
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import WaypointPath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.supervisor import Supervisor

R = 0.09
DT = 1.0 / 30.0
POST = CircleObstacle(2.953, 0.807, 0.089)
LOST = CircleObstacle(2.762, 0.472, R)  # r1 where it stood, as the stage maps a lost robot
ARENA = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=(POST, LOST))
START = ((2.958, 0.548, 2.87), (3.160, 0.570, 2.12))  # r2 and r3 at 30 s, r2 facing r1
# Its slot's track: from beyond the lost robot off to the north-west, 0.15 m/s.
PATH = ((2.6, 0.8), (1.4, 1.5))


def fly(seconds=12.0, toward_field=True):
    """r2 flown as a Flight tick does on held time: its distances to the start and to its
    slot each tick, the closest clearance, and how often its turn changed sign while held."""
    shapes = {name: FormationSpec(name, name, spacing_m=0.3) for name in ("row", "column")}
    sup = Supervisor(WaypointPath(list(PATH), 0.15), shapes, "row", 2, ARENA, robot_radius=R)
    stage = AvoidanceStage(np.full(2, R), ARENA, 3.0)
    stage.safety.toward_field = toward_field
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(2, 0.028), np.full(2, 0.12))
    pose = np.array(START, dtype=float)
    valid = np.ones(2, dtype=bool)
    out, clear, flips, last = [], np.inf, 0, 0.0
    for k in range(int(seconds / DT)):
        pose, w, held = flight_tick(sup, ctrl, stage, bases, pose, valid, k * DT, DT)
        if held[0]:
            flips += int(np.sign(w[0]) * last < 0.0)
            last = float(np.sign(w[0]))
        out.append(math.hypot(pose[0, 0] - START[0][0], pose[0, 1] - START[0][1]))
        clear = min(clear, float(obstacle_clearance(pose[:, :2], ARENA.circles_array(),
                                                    None).min()))
    return np.array(out), clear, flips


def test_the_robot_turns_the_way_the_field_sends_it_out_of_the_pocket():
    """Out of the pocket (0.15 m from where it stood) in 5.3 s, its turn flipping sign 6
    times while held; with the filter biasing it to its right as before, still in the
    pocket after 12 s, its turn flipping 65 times (the 8 starts within 5 mm and 0.05 rad of
    this one: 5.2-5.9 s and 2-8 flips, against never and 54-106)."""
    moved, clear, flips = fly()
    out = np.nonzero(moved > 0.15)[0]
    assert len(out) and out[0] * DT < 7.0
    assert flips <= 10
    assert clear >= R + 0.03 - 1e-9  # the filter's margin to the post and the lost robot


def test_biased_to_its_right_the_robot_stays_in_the_pocket():
    """The test above is not vacuous: without the rule the robot dithers where it stood."""
    moved, _, flips = fly(toward_field=False)
    assert moved.max() < 0.15
    assert flips > 30


def test_the_bias_turns_toward_the_field_only_against_what_stands():
    """One filter call, the pocket's geometry: r2 facing the lost robot at the filter's
    distance, driving on at 0.1 m/s, turning toward the heading it steers for (+4.5 rad/s,
    to -1.93 rad): biased toward it (+1.5) with the lost robot standing, to its right (-1.5)
    with the same robot flown (two robots that move keep the right-hand rule), and to its
    right with the rule off."""
    pose = np.array([START[0], (LOST.x, LOST.y, 0.0)])
    args = (pose, np.array([0.1, 0.0]), np.array([4.5, 0.0]))
    heading = np.array([-1.93, 0.0])
    f = SafetyFilter(np.full(2, R))
    _, w, held = f.apply(*args, np.array([True, False]), heading=heading)
    assert held[0] and w[0] == pytest.approx(1.5, abs=0.05)  # 1.5, less what f keeps
    _, w, held = f.apply(*args, np.array([True, True]), heading=heading)
    assert held[0] and w[0] == pytest.approx(-1.5, abs=0.05)
    f.toward_field = False
    _, w, held = f.apply(*args, np.array([True, False]), heading=heading)
    assert held[0] and w[0] == pytest.approx(-1.5, abs=0.05)
