"""The deadlock rule and its resolutions (docs/control.md, "Deadlock"), on held time."""

import numpy as np
import pytest

from nxtform.config import ArenaConfig, RectObstacle
from nxtform.control.avoidance import Obstacles
from nxtform.control.deadlock import (
    DeadlockParams,
    blockers,
    clear_sight,
    passing_order,
    pinned,
    rejoin_lag,
    stalled,
    yielders,
)
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import LinePath, WaypointPath
from nxtform.runtime.supervisor import Supervisor, transition_summary

P = DeadlockParams()
WALL = Obstacles(None, np.array([[1.0, -1.0, 1.2, 1.0]]))  # a wall across x = 1.0-1.2


def run_rule(errors, dt=1 / 30, watched=True):
    """Feed one robot's distances to the rule at `dt` steps; the times it was found stalled."""
    best, t_best = np.full(1, np.inf), np.zeros(1)
    found = []
    for k, e in enumerate(errors):
        t = k * dt
        s, best, t_best = stalled(np.array([e]), best, t_best, t, np.array([watched]), P)
        if s[0]:
            found.append(round(t, 6))
            best, t_best = np.array([e]), np.array([t])  # the caller's new window
    return found


def test_a_robot_that_makes_no_progress_is_stalled_after_the_window():
    found = run_rule([0.5] * 300)  # 10 s standing 0.5 m off its reference
    assert found and found[0] == pytest.approx(P.window_s, abs=1 / 30 + 1e-9)
    assert len(found) == 2  # and again one window later: the caller's window restarts


def test_progress_off_slot_or_unwatched_is_no_stall():
    # Closing 0.06 m every 3 s (more than progress_m in less than the window): never.
    closing = [1.0 - 0.02 * (k // 30) for k in range(600)]
    assert run_rule(closing) == []
    assert run_rule([0.08] * 300) == []  # within off_slot_m of its reference
    assert run_rule([0.5] * 300, watched=False) == []  # lost, or pinned by the arena
    # Slow drift just under progress_m per window is a stall.
    slow = [0.5 - 0.04 * k / 120 for k in range(300)]
    assert run_rule(slow)


def test_pinned_is_a_reference_within_a_radius_of_a_wall():
    refs = np.array([[1.1, 0.0], [0.95, 0.0], [0.5, 0.0]])
    assert pinned(WALL, refs, 0.09).tolist() == [True, True, False]


def test_clear_sight_sees_round_nothing():
    ends = np.array([[1.5, 0.0], [0.5, 0.5], [1.5, 3.0]])  # the last passes above the wall
    assert clear_sight(WALL, np.array([0.5, 0.0]), ends, 0.09, 0.04).tolist() == [
        False, True, True]


def test_rejoin_is_the_latest_point_of_the_route_in_sight():
    # The route ran round the wall's end (y > 1): the robot at (0.8, 0) sees neither its slot
    # behind the wall nor the route's metre along x = 1.5; the line to (1.1, 1.3), past the
    # wall's end, grazes the wall within a radius: (0.6, 1.3), 8 s back, is the latest in sight.
    route = np.array([[1.5, 0.0], [1.5, 0.6], [1.5, 1.2], [1.1, 1.3], [0.6, 1.3], [0.6, 0.6]])
    lags = np.arange(len(route)) * 2.0
    lag = rejoin_lag(WALL, np.array([0.8, 0.0]), route, lags, 0.09, 0.04)
    assert lag == 8.0
    # In sight of its slot: no need to go back; in sight of nothing: None.
    assert rejoin_lag(WALL, np.array([1.6, 0.0]), route, lags, 0.09, 0.04) == 0.0
    assert rejoin_lag(WALL, np.array([1.6, 0.0]), route[3:], lags[3:], 0.09, 0.04) is None


def test_the_robot_behind_in_the_passing_order_gives_way():
    poses = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [3.0, 0.0, 0.0]])
    order = passing_order(np.array([-0.6, -0.3, 0.0]), np.zeros(3), 0.12)
    both = np.array([True, True, True])
    assert yielders(poses, both, order, 0.6).tolist() == [1, -1, -1]
    # A neighbour that is not stalled is not waited for; a held-back reference drops back.
    assert (yielders(poses, np.array([True, False, True]), order, 0.6) == -1).all()
    held = passing_order(np.array([-0.6, -0.3, 0.0]), np.array([0.0, 5.0, 0.0]), 0.12)
    assert yielders(poses, both, held, 0.6).tolist() == [-1, 0, -1]


def test_a_robot_in_the_way_behind_in_the_passing_order_makes_way():
    # Robot 0 is stalled at (0, 0), its reference up and ahead at (0.3, 0.3); robot 1 holds
    # it at the filter's distance, above it, and is behind it in the passing order. The
    # routes run along +x, so robot 1 drops back (-x) past robot 0, not into it.
    refs = np.array([[0.3, 0.3, 0.0, 0.1, 0.0], [0.0, 0.3, 0.0, 0.1, 0.0],
                     [5.0, 5.0, 0.0, 0.1, 0.0]])
    stall = np.array([True, False, False])
    present = np.ones(3, dtype=bool)
    order = np.array([0.0, -0.3, -0.6])
    reach = 2 * 0.09 + 0.03 + P.block_m
    poses = np.array([[0.0, 0.0, 0.0], [-0.03, 0.22, 0.0], [0.0, -0.22, 0.0]])
    # Robot 2 is as close but below robot 0, away from its reference: not in its way.
    assert blockers(poses, refs, stall, present, order, reach).tolist() == [False, True, False]
    # Ahead in the passing order, not present, not close enough: none makes way.
    assert not blockers(poses, refs, stall, present, np.array([0.0, 0.3, -0.6]), reach).any()
    assert not blockers(poses, refs, stall, np.array([True, False, True]), order, reach).any()
    far = poses + np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]])
    assert not blockers(far, refs, stall, present, order, reach).any()
    # Routes along +y: robot 1 would drop back (-y) onto robot 0, so it stays (it would only
    # close the way more: a robot catching up with a team from behind).
    up = refs.copy()
    up[:, 2] = np.pi / 2
    assert not blockers(poses, up, stall, present, order, reach).any()


def test_after_the_path_ends_a_robot_in_the_way_drops_back_along_its_route():
    """The path has stopped (its slots stand): the lead's slot is ahead, past the other robot,
    who stands on its own slot at the filter's distance beside it (mission 197's mouth). When
    the lead stalls, the other makes way: its reference goes back along its route from the
    path's end (before, held back 'in time' from a standing path, it stayed on its slot)."""
    path = WaypointPath([(0.5, 1.5), (2.0, 1.5)], 0.12)  # stops at 12.5 s
    column = {"column": FormationSpec("column", "column", spacing_m=0.3)}
    sup = Supervisor(path, column, "column", 2, None)
    valid = np.ones(2, dtype=bool)
    t, dt = 0.0, 1 / 30
    while t < 14.0:
        sup.update(t, sup.slots(t)[:, :3], valid)
        t += dt
    slots = sup.slots(t)
    lead = int(np.argmax(sup.offsets[:, 0]))
    back = 1 - lead
    stuck = slots.copy()[:, :3]
    stuck[lead, :2] = slots[back, :2] + np.array([0.03, -0.22])  # beside robot `back`
    t0 = t
    while t < t0 + P.window_s + 0.2:
        sup.update(t, stuck, valid)
        t += dt
    events = [tr.detail for tr in sup.transitions if tr.kind == "deadlock"]
    assert f"robot {back} makes way for a stalled robot ahead of it (passing order)" in events
    ref = sup.references(t)
    # Dropped back along the line toward its start, by about yield_s at the path's pace.
    assert ref[back, 0] < slots[back, 0] - 0.25 and ref[back, 1] == pytest.approx(1.5)
    assert np.allclose(ref[lead, :2], slots[lead, :2])


def corridor_supervisor(n=2):
    arena = ArenaConfig(0.0, 0.0, 4.0, 3.0, walls=(RectObstacle(2.0, 0.0, 2.2, 1.2),))
    path = WaypointPath([(0.5, 1.5), (3.0, 1.5), (3.0, 0.4)], 0.12)
    column = {"column": FormationSpec("column", "column", spacing_m=0.3)}
    return Supervisor(path, column, "column", n, arena)


DT = 1 / 30


def stand_robot_1(stuck):
    """The corridor column flown on its slots until the path has turned south (24 s), then
    robot 1 held at `stuck` for the rule's window and half a second: the supervisor, when it
    was put there and the time now."""
    sup = corridor_supervisor()
    valid = np.ones(2, dtype=bool)
    t = 0.0
    while t < 24.0:
        sup.update(t, sup.slots(t)[:, :3], valid)
        t += DT
    assert not sup.transitions or all(tr.kind != "deadlock" for tr in sup.transitions)
    t_stuck = t
    while t < t_stuck + P.window_s + 0.5:
        poses = sup.slots(t)[:, :3]
        poses[1] = stuck
        sup.update(t, poses, valid)
        t += DT
    return sup, t_stuck, t


def test_supervisor_rejoins_a_robot_behind_a_wall_along_its_route():
    # Robot 1 is stuck west of the wall, its slot south-east beyond it: it does not move.
    sup, t_stuck, t = stand_robot_1(np.array([1.9, 0.6, 0.0]))
    events = [tr for tr in sup.transitions if tr.kind == "deadlock"]
    assert len(events) == 1 and events[0].t_start == pytest.approx(t_stuck + P.window_s, abs=DT)
    assert "robot 1 stalled, rejoins its route" in events[0].detail
    ref, slot = sup.references(t), sup.slots(t)
    assert np.allclose(ref[0], slot[0])  # the other robot's reference is its slot
    # Robot 1's is a point of its own route it can reach in a straight line: above the wall.
    assert ref[1, 1] > 1.2 + 0.09 and np.hypot(*(ref[1, :2] - slot[1, :2])) > 0.5
    # It runs to it at the catch-up pace, or, when the rejoin point's line grazes the wall's
    # corner, to the corner of the way round it (`control.route`) first, at the route speed.
    if sup.routed[1]:
        assert ref[1, 3] == sup.route_speed_m_s and ref[1, 0] < 2.0 - 0.09
    else:
        assert ref[1, 3] == pytest.approx(0.12 * (1 + P.catch_up))
    summary = transition_summary(sup.transitions)
    assert summary["deadlocks"] and summary["recovery_time_s"] == []


def test_a_robot_routed_to_a_point_at_its_feet_is_still_found_stalled():
    """A robot standing within a radius of a wall's face is routed to the point just outside
    the wall's grown box, 2 cm from it. That counted as being at its reference, and the
    rule's window restarted every tick: the robot was never found (hard mission 191: a robot
    on the face of a closing post's box, 31 cm off its slot for the last 35 s)."""
    stuck = np.array([1.93, 0.6, 0.0])  # 2 cm inside the wall's box grown by a radius
    sup, t_stuck, t = stand_robot_1(stuck)
    ref = sup.references(t)
    assert sup.routed[1] and np.hypot(*(ref[1, :2] - stuck[:2])) < 0.03
    events = [tr for tr in sup.transitions if tr.kind == "deadlock"]
    assert len(events) == 1 and events[0].t_start == pytest.approx(t_stuck + P.window_s, abs=DT)
    assert "robot 1 stalled" in events[0].detail


def test_supervisor_replans_the_assignment_when_nothing_else_helps():
    path = LinePath((0.0, 0.0), 0.0, 0.12)
    row = {"row": FormationSpec("row", "row", spacing_m=0.4)}
    sup = Supervisor(path, row, "row", 2, None)
    valid = np.ones(2, dtype=bool)
    # The robots stand where they are, each nearer the other's slot, for a long time.
    poses = np.array([[0.0, -0.3, 0.0], [0.0, 0.3, 0.0]])
    sup.update(0.0, poses, valid)
    before = sup.offsets.copy()
    poses = np.array([[-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]])
    for k in range(1, int(30 * P.window_s * P.replan_after) + 3):
        sup.update(k / 30, poses, valid)
    events = [tr for tr in sup.transitions if tr.kind == "deadlock"]
    # Each robot stalls once a window (both in sight of their routes), and at the third the
    # assignment is made again from where they stand: each takes the other's slot.
    assert [tr.detail for tr in events[:-1]] == [
        f"robot {i} stalled, its route is in sight (stall {k})"
        for k in range(1, P.replan_after) for i in (0, 1)]
    assert events[-1].detail == "robots 0,1 stalled: slot assignment re-planned"
    assert events[-1].t_start == pytest.approx(P.replan_after * P.window_s, abs=0.05)
    assert np.allclose(sup.offsets, before[::-1])


def test_without_the_rule_nothing_is_watched():
    path = LinePath((0.0, 0.0), 0.0, 0.12)
    row = {"row": FormationSpec("row", "row", spacing_m=0.4)}
    sup = Supervisor(path, row, "row", 2, None, deadlock=None)
    for k in range(400):
        sup.update(k / 30, np.array([[-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]]), np.ones(2, bool))
    assert sup.priority is None and not sup.transitions[1:]
