"""The avoidance stage in closed loop: clustered posts, and robots that route around each other.

The deadlock these tests pin down: two posts closer together than a robot's width, each with
its own side held per robot since the moment it engaged, can be passed on opposite sides; the
two orbits then steer the robot into the gap between them, where the safety filter holds it
for good (tools/scenarios.py scenario 2: robots held for 40 s). The field now picks one side
per robot for a cluster of posts.
"""


import math

import numpy as np
import pytest

from nxtform.control import avoidance
from nxtform.control.avoidance import (
    NeighbourField,
    ObstacleField,
    obstacle_clearance,
    obstacle_clusters,
)
from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import LinePath
from nxtform.control.tracking import ControlOutput, VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.geometry import integrate_unicycle, wrap
from nxtform.runtime.avoidance_stage import AvoidanceStage

R = 0.09  # robot radius, as in configs/fleet.yaml
D_MIN = 2 * R + 0.03  # the safety filter's pair distance with its default margin
DT = 1.0 / 30.0  # the dry run's tick


def test_clusters_are_the_chains_of_posts_a_robot_cannot_pass_between():
    circles = np.array([
        [0.0, 0.0, 0.05], [0.2, 0.0, 0.05],  # 0.10 m apart: one cluster
        [0.4, 0.0, 0.05],  # 0.10 m from the second: joins it through the chain
        [1.5, 0.0, 0.05],  # far from everything: alone
        [3.0, 0.0, 0.05], [3.3, 0.0, 0.05],  # 0.20 m apart: a robot fits between (gap 0.15)
    ])
    assert obstacle_clusters(circles, 0.15).tolist() == [0, 0, 0, 3, 4, 5]
    assert obstacle_clusters(circles, 0.25).tolist() == [0, 0, 0, 3, 4, 4]
    assert obstacle_clusters(np.zeros((0, 3)), 0.2).tolist() == []


def test_a_robot_aimed_between_two_close_posts_passes_both_on_one_side():
    # Posts above and below the robot's line of approach, 8 cm apart: per post, h x u picks
    # opposite sides, and the two orbits point into the gap.
    circles = np.array([[0.0, 0.1, 0.06], [0.0, -0.1, 0.06]])
    pose = np.array([[-0.3, 0.0, 0.0]])
    alone = ObstacleField(circles, None, np.full(1, R), cluster_gap_m=-1.0)
    theta_alone, _ = alone.blend(pose, np.zeros(1))
    assert sorted(alone.side[0].tolist()) == [-1.0, 1.0]  # the old per-post choice
    assert abs(theta_alone[0]) < 0.1  # ... heads straight for the gap
    field = ObstacleField(circles, None, np.full(1, R))
    theta, weight = field.blend(pose, np.zeros(1))
    assert weight[0] > 0.5 and abs(field.side[0, 0]) == 1.0
    assert field.side[0, 0] == field.side[0, 1]
    assert abs(theta[0]) > 0.5  # turned away from the gap, around the pair


def fly(stage, posts, kind="row", n=3, seconds=40.0, spacing=0.3, start_x=0.0):
    """A formation along +x at 0.12 m/s through `stage` (steer -> saturate -> guard), as in a
    Flight tick. Closest pair distance, closest post clearance, and the worst slot error of
    each tick."""
    path = LinePath((start_x, 0.0), 0.0, 0.12)
    slots = FormationSpec("f", kind, spacing_m=spacing).slots_for(n)
    for p in posts:
        stage.add_obstacle(*p)
    ctrl = VectorFieldController()
    bases = DriveBases(np.full(n, 0.028), np.full(n, 0.12))
    pose = slot_states(path.state(0.0), slots)[:, :3].copy()
    active = np.ones(n, bool)
    circles = np.array(posts).reshape(-1, 3)
    closest, clear, err = np.inf, np.inf, []
    for k in range(int(seconds / DT)):
        out = ctrl.compute(pose, slot_states(path.state(k * DT), slots))
        v, w = stage.steer(pose, out, active)
        v, w, _ = bases.saturate(v, w, np.full(n, 15.0), 0.35)
        v, w, _ = stage.guard(pose, v, w, active)
        pose = integrate_unicycle(pose, v, w, DT)
        d = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
        d[np.eye(n, dtype=bool)] = np.inf
        closest = min(closest, float(d.min()))
        if len(circles):
            clear = min(clear, float(obstacle_clearance(pose[:, :2], circles, None).min()))
        err.append(float(out.e_l.max()))
    return closest, clear, np.array(err)


# Two posts straddling the row's centre lane, 1.4 cm apart, and two more pairs off-centre.
CLUSTERS = [
    [(1.5, -0.033, 0.066), (1.633, 0.027, 0.058)],
    [(1.5, -0.054, 0.066), (1.38, 0.019, 0.072)],
    [(1.5, 0.175, 0.069), (1.65, 0.357, 0.089)],
]


@pytest.mark.parametrize("posts", CLUSTERS)
def test_a_row_passes_a_two_post_cluster_without_stuck_robots(posts):
    closest, clear, err = fly(AvoidanceStage(np.full(3, R), None, 3.0), posts)
    assert closest >= D_MIN - 1e-9
    assert clear >= R + 0.03 - 1e-9  # the filter's hard margin to the posts
    assert err[-150:].max() < 0.02  # all three back on their slots for the last 5 s


def test_without_the_cluster_the_same_row_gets_stuck():
    """The test above is not vacuous: posts taken one by one trap a robot at the pair (with
    the deadlock breaker off, which would get it out later)."""
    stage = AvoidanceStage(np.full(3, R), None, 3.0, cluster_gap_m=-1.0, stall_ticks=10**9)
    _, clear, err = fly(stage, CLUSTERS[0])
    assert err[-1] > 1.0  # a robot is still at the posts, metres behind its slot
    assert clear == pytest.approx(R + 0.03, abs=2e-3)  # held by the filter against a post


def test_stage_keeps_its_field_and_sides_while_the_map_is_unchanged():
    stage = AvoidanceStage(np.full(1, R), None, 3.0)
    stage.add_obstacle(1.0, 0.0, 0.1)
    ctrl = VectorFieldController()
    pose = np.array([[0.6, 0.0, 0.0]])
    refs = slot_states(LinePath((0.6, 0.0), 0.0, 0.12).state(1.0), np.zeros((1, 2)))
    stage.steer(pose, ctrl.compute(pose, refs), np.ones(1, bool))
    field = stage._field
    assert field is not None and field.side[0, 0] != 0.0
    stage.steer(pose, ctrl.compute(pose, refs), np.ones(1, bool))
    assert stage._field is field
    stage.add_obstacle(2.0, 1.0, 0.1)
    stage.steer(pose, ctrl.compute(pose, refs), np.ones(1, bool))
    assert stage._field is not field


# ------------------------------------------------------------- other robots as moving obstacles


def test_neighbours_deflect_only_robots_on_a_collision_course():
    field = NeighbourField(np.full(2, R))
    ones = np.ones(2, bool)
    speed = np.full(2, 0.15)
    # Head-on, 0.35 m apart: both turn away, both to their right (counter-clockwise about
    # the other).
    head_on = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, math.pi]])
    theta, weight = field.blend(head_on, head_on[:, 2], np.zeros(2), speed, ones)
    assert np.all(weight > 0.5) and field.side.tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert theta[0] < -0.3 and wrap(theta[1] - math.pi) < -0.3  # both turned right
    # Abreast, following at the same speed, or parting: no deflection at all.
    for poses in (np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.0]]),
                  np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]),
                  np.array([[0.0, 0.0, math.pi], [0.3, 0.0, 0.0]])):
        theta, weight = field.blend(poses, poses[:, 2], np.zeros(2), speed, ones)
        assert weight.tolist() == [0.0, 0.0] and theta.tolist() == poses[:, 2].tolist()
    # An inactive robot is left to the static map (the stage maps it as a post).
    _, weight = field.blend(head_on, head_on[:, 2], np.zeros(2), speed, np.array([True, False]))
    assert weight.tolist() == [0.0, 0.0]


def test_a_robot_held_still_is_seen_standing_whatever_its_law_asks():
    """Plain mission 157's knot, two of its robots: robot 1 held still by the filter 0.21 m
    south-west of robot 0, both facing about south-east. Seen at its law's speed along its
    pose heading, robot 1 seemed to move, and robot 0's side about it turned over as that
    speed grew (0.20 -> 0.24 m/s: heading -0.71 -> +2.3 rad), tick after tick as the speeds
    changed. Seen at what the filter sent it (0: standing), the side holds."""
    field = NeighbourField(np.full(2, R))
    poses = np.array([[1.26, 1.19, -1.1], [1.11, 1.04, -0.78]])
    desired = np.array([-1.25, -0.80])
    ones = np.ones(2, bool)
    seen, standing = [], []
    for law_speed in (0.16, 0.20, 0.24, 0.28, 0.32):
        speed = np.array([0.28, law_speed])
        for moving, out in ((None, seen), (np.array([0.28, 0.0]), standing)):
            field.reset()
            theta, weight = field.blend(poses, desired, np.zeros(2), speed, ones, moving)
            assert weight[0] > 0.9
            out.append((round(float(theta[0]), 2), field.side[0, 1]))
    # the side turned over with robot 1's law speed, and robot 0 with it
    assert {side for _, side in seen} == {-1.0, 1.0} and max(h for h, _ in seen) > 2.2
    assert set(standing) == {(-0.71, -1.0)}  # clockwise about it, at every speed


def test_a_robot_crossing_a_neighbours_lane_passes_behind_it():
    # Robot 0 heads up (+y) across the lane of robot 1, which drives along +x just ahead
    # of the crossing point: 0 should go behind 1 (to 0's left, clockwise about 1).
    field = NeighbourField(np.full(2, R))
    poses = np.array([[0.0, -0.3, math.pi / 2], [-0.05, 0.0, 0.0]])
    theta, weight = field.blend(poses, poses[:, 2], np.zeros(2), np.array([0.1, 0.1]),
                                np.ones(2, bool))
    assert weight[0] > 0.0 and field.side[0, 1] == -1.0
    assert theta[0] > math.pi / 2  # turned left, toward the lane behind robot 1


def seek(pose, goals, v_max=0.2):
    """Goal seeking as a ControlOutput: head for the goal, slow down near it."""
    dx, dy = (goals - pose[:, :2]).T
    dist = np.hypot(dx, dy)
    err = wrap(pose[:, 2] - np.arctan2(dy, dx))
    there = dist < 0.01
    v = np.where(there, 0.0, np.minimum(v_max, 0.8 * dist) * np.clip(np.cos(err), 0.2, 1.0))
    return ControlOutput(v, np.where(there, 0.0, -3.0 * err), dist, np.where(there, 0.0, err),
                         np.zeros(len(pose)))


def cross(start, goals, neighbours, seconds):
    """Goal seeking through the stage; filter-limited ticks, closest pair, arrival time."""
    n = len(start)
    stage = AvoidanceStage(np.full(n, R), None, 3.0, neighbours=neighbours)
    pose, active = start.copy(), np.ones(n, bool)
    limited, closest = 0, np.inf
    for k in range(int(seconds / DT)):
        v, w = stage.steer(pose, seek(pose, goals), active)
        v, w, lim = stage.guard(pose, v, w, active)
        limited += int(lim.any())
        pose = integrate_unicycle(pose, v, w, DT)
        d = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
        d[np.eye(n, dtype=bool)] = np.inf
        closest = min(closest, float(d.min()))
        if np.all(np.hypot(*(pose[:, :2] - goals).T) < 0.05):
            return limited, closest, (k + 1) * DT
    return limited, closest, None


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_robots_crossing_through_one_point_route_around_each_other(n):
    """With the neighbours in the field the robots give way before the filter has to brake
    them: far fewer limited ticks, and all arrive sooner (five take 31-47 s on the filter
    alone, 14-38 s with the field).

    Flown from four starts a little off the symmetric one (each robot within a few degrees
    of its place on the circle and of its heading): the exactly symmetric start is a single
    degenerate case, which a change elsewhere in the field can tip either way (three robots:
    30 limited ticks before the held robots were seen standing, 172 since; over these
    starts 426 -> 443, and four robots' 910 -> 636)."""
    rng = np.random.default_rng(n)
    on, off = 0, 0
    for _ in range(4):
        a = np.arange(n) * 2 * math.pi / n + rng.normal(0.0, 0.05, n)
        start = np.column_stack([0.8 * np.cos(a), 0.8 * np.sin(a),
                                 a + math.pi + rng.normal(0.0, 0.1, n)])
        goals = -start[:, :2]
        lim_on, closest, t_on = cross(start, goals, True, 40.0)
        lim_off, _, t_off = cross(start, goals, False, 90.0)
        assert closest >= D_MIN - 1e-9
        assert t_on is not None and t_off is not None and t_on < t_off
        on, off = on + lim_on, off + lim_off
    assert on < 0.5 * off


# ------------------------------------------------------------------------ deadlock breaker


@pytest.mark.parametrize("post_y", [-0.03, 0.0])
def test_a_post_with_a_wall_just_beyond_it_is_passed_on_its_open_side(post_y, monkeypatch):
    """A robot whose path runs just left of a post with a wall 6 cm beyond it, too narrow to
    pass: the field passes the post on the side the wall leaves open (`wall_bound_sides`),
    and the robot goes round the far side at once, with the breaker or without it. With the
    field blind to the wall, as before, h x u sent it into the gap, the filter held it there,
    and only the breaker's flip, after `stall_ticks` limited ticks without progress, took it
    round the far side: still the way out of a trap the side rule walks into."""

    def flown(stall_ticks: int):
        stage = AvoidanceStage(np.full(1, R), None, 3.0, stall_ticks=stall_ticks)
        stage.walls = np.array([[1.3, post_y + 0.12, 1.8, 0.6]])
        _, clear, err = fly(stage, [(1.5, post_y, 0.06)], n=1, seconds=40.0)
        return stage.flips, clear, err, stage.take_events()

    for stall_ticks in (90, 10**9):  # the breaker, and none: not needed
        flips, clear, err, events = flown(stall_ticks)
        assert flips == 0 and not events
        assert clear >= R + 0.03 - 1e-9
        assert err[-150:].max() < 0.02  # on its slot for the last 5 s
    monkeypatch.setattr(avoidance, "wall_bound_sides",
                        lambda c, r, gap: np.zeros(len(c), dtype=complex))
    (flips, clear, err, events), (no_flips, _, err_without, no_events) = flown(90), flown(10**9)
    assert flips >= 1 and no_flips == 0
    # each flip is a line of the run's deadlock resolutions
    assert len(events) == flips and not no_events
    assert events[0] == ("robot 0 held 90 ticks by the safety filter without progress: passes "
                         "its obstacles the other way")
    assert clear >= R + 0.03 - 1e-9
    assert err[-150:].max() < 0.02  # on its slot for the last 5 s
    assert err_without[-1] > 1.0  # without the breaker it is still at the post


def test_only_flown_robots_count_as_stalled():
    """A lost robot is held still by the filter while its slot moves on: no deadlock, no flip.
    The same robot flown into the post, held there without progress, is flipped."""
    pose = np.array([[0.0, 0.0, 0.0]])
    out = ControlOutput(np.full(1, 0.2), np.zeros(1), np.full(1, 1.0), np.zeros(1), np.zeros(1))
    flips = []
    for flown in (False, True):
        stage = AvoidanceStage(np.full(1, R), None, 3.0)
        stage.add_obstacle(0.2, 0.0, 0.05)
        active = np.full(1, flown)
        limited = 0
        for _ in range(200):
            stage.steer(pose, out, active)
            # The controller's command straight into the filter: toward the post, held.
            limited += int(stage.guard(pose, out.v, out.w, active)[2][0])
        assert limited == 200  # held by the filter every tick, both ways
        flips.append(stage.flips)
    assert flips[0] == 0 and flips[1] >= 1


def test_a_robot_held_behind_a_flown_neighbour_is_not_flipped_round_a_post():
    """The breaker flips the sides of obstacles, so it counts the ticks an obstacle holds a
    robot, not those a flown neighbour does (tools/scenarios.py plain mission 172: r2, held
    behind r5 on the same orbit round a post for 83 of its 90 ticks, was flipped 3/4 of the
    way round and sent back the long way, and r4, held by r2, the same: RMS 28 cm). Held by
    a neighbour while pressed against an obstacle (caught between the two, the gap standoff
    of tests/runtime/test_gap_standoff.py) still counts, and so does a lost robot."""
    out = ControlOutput(np.full(2, 0.2), np.zeros(2), np.full(2, 1.0), np.zeros(2),
                        np.zeros(2))

    def flips(pose_1, post, active=(True, True)):
        stage = AvoidanceStage(np.full(2, R), None, 3.0)
        stage.add_obstacle(*post)
        poses = np.array([[0.0, 0.0, 0.0], pose_1])
        act = np.array(active)
        held = 0
        for _ in range(200):
            v, w = stage.steer(poses, out, act)
            # robot 1 stands (its own command zero); robot 0 is sent on into it
            v[1], w[1] = 0.0, 0.0
            held += int(stage.guard(poses, v, w, act)[2][0])
        assert held >= 90  # robot 0 held (until the flip turns it away, where one comes)
        return stage.flips, held

    ahead = [0.2, 0.0, 0.0]  # robot 1 0.2 m ahead, inside the filter's 0.21 m
    # a post ahead on the left, its surface 0.2 m beyond the filter's distance: the field's
    # side about it engaged, the post not what holds robot 0
    assert flips(ahead, (0.3, 0.25, 0.05)) == (0, 200)
    # robot 1 lost: an obstacle of the map, flipped
    assert flips(ahead, (0.3, 0.25, 0.05), active=(True, False))[0] >= 1
    # pressed against the post (within `tight_m` of its filter distance), held by robot 1
    assert flips(ahead, (0.05, 0.22, 0.09))[0] >= 1
