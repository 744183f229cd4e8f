"""Two robots in a standoff at the mouth of a gap too narrow for them (hard mission 108).

Two posts of one cluster, 0.23 m apart surface to surface: a robot needs 0.24 m past the
safety filter. In mission 108 the field took r5 into the gap's mouth (3 cm from both posts,
inside the filter's distance of each), and r4, whose slot lay beyond r5, stood 0.207 m from
it (under the filter's 0.21 m), facing it. The only headings that move r5 away from both
posts lie in a cone 24 degrees wide, roughly toward r4; the field never aimed it there and the
filter's turn bias flipped it from one post to the other every tick. Both stood there from
28 s to the end of the 60 s mission. Now the field fills the gap (a bridge over it) and a
cornered robot leaves along its cone, the one in its way backing off (docs/control.md, 5b).
"""

import math

import numpy as np
import pytest
from closed_loop import flight_tick

from nxtform.config import ArenaConfig, CircleObstacle
from nxtform.control import avoidance
from nxtform.control.avoidance import ObstacleField, Obstacles, escape_cones, obstacle_clearance
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import WaypointPath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.supervisor import Supervisor

R = 0.09
DT = 1.0 / 30.0
D_MIN = 2 * R + 0.03  # the filter's pair distance
# Mission 108's posts: the last two are one cluster (surface gap 0.228 m < 0.28 m).
POSTS = (CircleObstacle(1.625, 1.904, 0.060), CircleObstacle(2.161, 2.262, 0.073),
         CircleObstacle(1.892, 2.508, 0.064))
ARENA = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=POSTS)
# Where mission 108's r5 and r4 stood at 45 s.
TRAPPED = (2.050, 2.416, -2.34)
OUTSIDE = (2.169, 2.585, -2.03)
# A column of two whose path ends beyond the gap, left of the posts: both slots lie through
# the gap, r4's (the column's rear) beyond r5.
PATH = ((1.45, 2.2), (1.25, 2.2))


def fly(seconds=40.0, escape=True, trapped=TRAPPED):
    """The two robots flown as a Flight tick does (supervisor references -> law -> field ->
    saturation -> safety filter) on held time: each tick's distances to the slots `(K, 2)`,
    the closest post clearance, the closest pair distance and the stage's events."""
    column = {"column": FormationSpec("column", "column", spacing_m=0.3)}
    sup = Supervisor(WaypointPath(list(PATH), 0.05), column, "column", 2, ARENA, robot_radius=R)
    stage = AvoidanceStage(np.full(2, R), ARENA, 3.0, escape=escape)
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(2, 0.028), np.full(2, 0.12))
    pose = np.array([trapped, OUTSIDE], dtype=float)
    valid = np.ones(2, dtype=bool)
    err, clear, pair = [], np.inf, np.inf
    for k in range(int(seconds / DT)):
        t = k * DT
        pose, _, _ = flight_tick(sup, ctrl, stage, bases, pose, valid, t, DT)
        err.append(np.hypot(*(pose[:, :2] - sup.slots(t)[:, :2]).T))
        clear = min(clear, float(obstacle_clearance(pose[:, :2], ARENA.circles_array(),
                                                    None).min()))
        pair = min(pair, float(np.hypot(*(pose[0, :2] - pose[1, :2]))))
    return np.array(err), clear, pair, stage.take_events()


def test_the_trapped_robots_way_out_is_a_narrow_cone():
    obstacles = Obstacles(ARENA.circles_array(), None)
    count, way, half = escape_cones(obstacles, np.array([TRAPPED[:2], OUTSIDE[:2]]),
                                    np.full(2, R + 0.03), 0.02)
    assert count.tolist() == [2, 0]
    # 36-60 degrees: away from both posts at once, toward where r4 stands
    assert math.degrees(np.angle(way[0])) == pytest.approx(47.6, abs=1.0)
    assert math.degrees(half[0]) == pytest.approx(12.0, abs=1.0)
    assert half[1] == pytest.approx(0.5 * math.pi)  # nothing tight: no cone


# Mission 108's r5 on its way into the gap (27.9-29 s), its slot beyond post (1.892, 2.508),
# and the gap's axis into it (perpendicular to the line of the posts' centres, south-west).
WAY_IN = ((2.182, 2.513), (2.131, 2.490), (2.094, 2.464), (2.070, 2.445))
SLOT = (1.87, 2.53)
INTO_GAP = 0.5 * math.pi + math.atan2(2.508 - 2.262, 1.892 - 2.161)


def headings_into_gap(side):
    """At each point of WAY_IN, the field's heading's component along INTO_GAP, with the
    posts' cluster passed on `side` (clockwise, -1: what the stage's breaker had flipped
    it to)."""
    out = []
    for xy in WAY_IN:
        field = ObstacleField(ARENA.circles_array(), None, np.full(1, R))
        pose = np.array([[xy[0], xy[1], 0.0]])
        theta_d = np.full(1, math.atan2(SLOT[1] - xy[1], SLOT[0] - xy[0]))
        field.blend(pose, theta_d)
        field.cluster_side[0, field.label[1]] = side
        field._hold[0] = 10
        theta, weight = field.blend(pose, theta_d)
        assert weight[0] > 0.8
        out.append(math.cos(theta[0] - INTO_GAP))
    return np.array(out)


def test_the_bridge_keeps_the_field_from_leading_into_the_gap(monkeypatch):
    """Passed clockwise, the post ahead's orbit led r5 straight down into the gap once the
    other post was behind its heading (released); with the gap bridged the field turns it
    along the bridge instead, toward the near post's far side."""
    assert headings_into_gap(-1.0).max() < 0.5
    assert headings_into_gap(1.0).max() < 0.5
    no_bridges = (np.zeros(0, dtype=int), np.zeros(0, dtype=int))
    monkeypatch.setattr(avoidance, "cluster_bridges", lambda circles, gap: no_bridges)
    assert headings_into_gap(-1.0).min() > 0.85  # before: into the gap, within 32 degrees


# r5's start and 16 starts about it, within 1 cm and 0.1 rad: which of them resolve is a knot's
# outcome (the escape, the breaker's flips and the re-joins), and one start alone showed only
# which way one draw went (docs/control.md, 5b and 5c).
NEAR = [(TRAPPED[0] + dx, TRAPPED[1] + dy, TRAPPED[2] + dth)
        for dx in (-0.01, 0.01) for dy in (-0.01, 0.01) for dth in (-0.1, 0.0, 0.1, 0.05)]


def test_the_standoff_at_the_gap_resolves_from_most_starts():
    """Both robots on their slots within 45 s from 14 of the 16 starts near mission 108's,
    in 22-41 s (session 16: driving the field's share at the speed once aligned after a
    second held; 6 of 16 before it, with session 15's two rules, 5 before those)."""
    resolved = 0
    for start in NEAR:
        err, clear, pair, _ = fly(45.0, trapped=start)
        done = np.nonzero((err < 0.05).all(axis=1))[0]
        resolved += bool(len(done))
        # Started inside the filter's distances (2-4 cm from both posts, 0.19-0.22 m apart),
        # the filter lets them only open those, never close them further.
        xy = np.array([start[:2], OUTSIDE[:2]])
        clear0 = float(obstacle_clearance(xy, ARENA.circles_array(), None).min())
        pair0 = math.hypot(start[0] - OUTSIDE[0], start[1] - OUTSIDE[1])
        assert clear >= min(clear0, R + 0.03) - 1e-4
        assert pair >= min(pair0, D_MIN) - 1e-4
    assert resolved >= 12
    err, _, _, _ = fly(45.0)  # and from mission 108's own start (24.3 s; none within 60 s before)
    assert len(np.nonzero((err < 0.05).all(axis=1))[0])


def test_the_cornered_robot_leaves_along_its_way_out():
    """From mission 108's start: r5 cornered and driving out along its way out, r4 backing off
    out of it, both in the stage's log of resolutions."""
    _, clear, pair, events = fly(10.0)
    assert clear >= R + 0.0268 - 1e-4
    assert pair >= 0.2067 - 1e-4 and pair < D_MIN
    assert "robot 0 cornered against 2 obstacles: drives out along its way out" in events
    assert "robot 1 backs off out of a cornered robot's way out" in events


def test_without_the_escape_the_robots_stay_in_the_standoff():
    """The test above is not vacuous: with the cornered robot's escape off, r5 still stands
    in the gap's mouth at the end (the bridge alone does not aim it into its cone)."""
    err, _, _, _ = fly(escape=False)
    assert err[-1, 0] > 0.3
