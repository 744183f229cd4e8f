"""A robot the obstacle field steers away from its slot goes round at the law's aligned speed.

Plain mission 27 of `tools/scenarios.py --count 200` (its longest stall, 32.4 s): r2 stood from
25 s to 41 s in the pocket between a post and r1, lost 0.21 m from the post (one cluster for the
field), its slot running away to the north-west. The field sent it round the cluster, away from
its slot, and the arc law's speed divides by the cosine of the robot's heading against its
path's: turned away from the path, the law gave it the creep floor, a fifth of its slot's speed
(3-4 cm/s), so each side the field or the breaker chose was hardly begun before the next one
(docs/control.md, 5b). Now a robot the field steers goes at the speed the law would give it
heading along its own field (`ControlOutput.v_aligned`), where that is the larger.
"""

import math

import numpy as np
from closed_loop import flight_tick

from nxtform.config import ArenaConfig, CircleObstacle
from nxtform.control.avoidance import obstacle_clearance
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import WaypointPath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.supervisor import Supervisor

R = 0.09
DT = 1.0 / 30.0
D_MIN = 2 * R + 0.03  # the filter's pair distance
POST = CircleObstacle(2.953, 0.807, 0.089)  # mission 27's post
ARENA = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=(POST,))
# r2 at 28.8 s, facing the lost r1 at the filter's distance of it, and r1 where it was lost.
POCKET = (2.958, 0.548, 2.90)
LOST = (2.748, 0.475, 2.97)
# Its slot's way from beside the post to the north-west, at mission 27's slot speed.
PATH = ((2.75, 0.75), (1.5, 1.6))


def fly(aligned_speed=True, seconds=15.0):
    """The pocket flown as a Flight tick flies it (supervisor references -> law -> field ->
    saturation -> safety filter) on held time, r1 not seen (lost where it stands): per tick
    (t, x, y, distance to the slot), the closest post clearance and distance to r1."""
    column = {"column": FormationSpec("column", "column", spacing_m=0.3)}
    sup = Supervisor(WaypointPath(list(PATH), 0.15), column, "column", 2, ARENA, robot_radius=R)
    stage = AvoidanceStage(np.full(2, R), ARENA, 3.0, aligned_speed=aligned_speed)
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(2, 0.028), np.full(2, 0.12))
    pose = np.array([POCKET, LOST], dtype=float)
    valid = np.array([True, False])
    rows, clear, pair = [], np.inf, np.inf
    for k in range(int(seconds / DT)):
        t = k * DT
        pose, _, _ = flight_tick(sup, ctrl, stage, bases, pose, valid, t, DT)
        pose[1] = LOST  # a lost robot stands
        rows.append((t, pose[0, 0], pose[0, 1],
                     math.hypot(*(pose[0, :2] - sup.slots(t)[0, :2]))))
        clear = min(clear, float(obstacle_clearance(pose[:1, :2], ARENA.circles_array(),
                                                    None)[0]))
        pair = min(pair, math.hypot(*(pose[0, :2] - pose[1, :2])))
    return np.array(rows), clear, pair


def mean_speed(rows, t0, t1):
    """Mean ground speed (m/s) between times t0 and t1 of `fly`'s rows."""
    k0, k1 = int(t0 / DT), int(t1 / DT)
    step = np.hypot(np.diff(rows[k0:k1 + 1, 1]), np.diff(rows[k0:k1 + 1, 2]))
    return float(step.sum() / (t1 - t0))


def test_a_robot_sent_round_a_cluster_goes_at_its_aligned_speed_and_reaches_its_slot():
    rows, clear, pair = fly()
    assert mean_speed(rows, 0.0, 5.0) > 0.2  # round the cluster near the robots' top speed
    assert rows[int(10.0 / DT):, 3].max() < 0.02  # on its slot from 10 s on
    # The filter's distances kept (it starts on the lost robot's)
    assert clear >= R + 0.03 - 1e-3
    assert pair >= D_MIN - 1e-3


def test_at_the_law_s_own_speed_the_robot_crawls_and_is_far_off_at_10_s():
    """The test above is not vacuous: with the law's speed for its heading (as before), the
    robot creeps round at a few cm/s and is more than a metre off its slot at 10 s."""
    rows, _, _ = fly(aligned_speed=False)
    assert mean_speed(rows, 0.0, 5.0) < 0.05
    assert rows[int(10.0 / DT), 3] > 1.0
