"""The free-space look-ahead: what fits, the scale floor, passable posts, the chooser's rule."""

import numpy as np
from bitwise import same

from nxtform.config import ArenaConfig, CircleObstacle, RectObstacle
from nxtform.control.choice import CandidateSet, FormationChooser, candidate_set
from nxtform.control.formation import FormationSpec
from nxtform.control.freespace import (
    Candidate,
    FreeSpace,
    FreeSpaceParams,
    Verdict,
    corridor_flanks,
    scales_for,
    target_samples,
)
from nxtform.control.reference import CirclePath, WaypointPath
from nxtform.scenario.flyable import longest_unfit

ARENA = ArenaConfig(0.0, 0.0, 4.0, 3.0)
CORRIDOR = ArenaConfig(
    0.0, 0.0, 4.0, 3.0,
    walls=(RectObstacle(2.4, 0.0, 2.8, 1.2), RectObstacle(2.4, 1.8, 2.8, 3.0)),
    corridors=(RectObstacle(2.4, 1.2, 2.8, 1.8),),
)
FORMATIONS = {"row": FormationSpec("row", "row", 0.3),
              "column": FormationSpec("column", "column", 0.3)}
EAST = np.array([[2.0, 1.5, 0.0]])


def test_slot_past_the_edge_intrudes_by_its_distance():
    space = FreeSpace(ARENA, 0.09)
    # One slot 0.2 m from the bottom edge: needs 0.09 + 0.05, is clear by 0.06.
    clear = space.weigh(EAST, np.array([[[0.0, -1.3]]]))
    out = space.weigh(EAST, np.array([[[0.0, -1.45]]]))  # 0.05 from the edge: 0.09 inside
    assert np.isclose(clear[0, 0], -0.06) and np.isclose(out[0, 0], 0.09)


def test_corridor_flanks_block_a_row_beside_the_mouth_even_without_walls():
    no_walls = ArenaConfig(0.0, 0.0, 4.0, 3.0, corridors=(RectObstacle(2.0, 1.2, 2.8, 1.8),))
    space = FreeSpace(no_walls, 0.09)
    row = FORMATIONS["row"].slots_for(5)[None]
    col = FORMATIONS["column"].slots_for(5)[None]
    at_mouth = np.array([[2.6, 1.5, 0.0]])  # the target inside the passage
    assert space.weigh(at_mouth, row)[0, 0] > 0.0
    assert space.weigh(at_mouth, col)[0, 0] <= 0.0


def test_corridor_through_walls_runs_across_its_shorter_side():
    # 0.4 m long and 0.6 m wide: the walls above and below say which sides are its flanks.
    flanks = corridor_flanks(CORRIDOR)
    assert np.allclose(flanks[:, [0, 2]], [[2.4, 2.8], [2.4, 2.8]])


def test_post_with_room_beside_it_is_passable_and_one_against_a_wall_is_not():
    open_post = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=(CircleObstacle(2.0, 1.5, 0.08),))
    # The same post with walls leaving no robot's width on either side of it, across the path.
    walled = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=(CircleObstacle(2.0, 1.5, 0.08),),
                         walls=(RectObstacle(1.9, 0.0, 2.1, 1.35),
                                RectObstacle(1.9, 1.65, 2.1, 3.0)))
    slot = np.array([[[0.0, 0.0]]])  # right on the post
    assert FreeSpace(open_post, 0.09).weigh(EAST, slot)[0, 0] <= 0.0
    assert FreeSpace(walled, 0.09).weigh(EAST, slot)[0, 0] > 0.0


def test_lost_robot_counts_like_a_post():
    space = FreeSpace(CORRIDOR, 0.09)
    in_passage = np.array([[2.6, 1.5, 0.0]])
    slot = np.array([[[0.0, 0.0]]])
    assert space.weigh(in_passage, slot)[0, 0] <= 0.0
    # A robot lost in the middle of the passage blocks it: no room beside it.
    assert space.weigh(in_passage, slot, lost=np.array([[2.6, 1.5]]))[0, 0] > 0.0


def test_scale_floor_keeps_slots_two_radii_apart():
    params = FreeSpaceParams(scale_floor=0.1)
    scales = scales_for(FORMATIONS["column"].slots_for(4), 0.09, params)
    # two radii plus the pair clearance: beyond the robot field's orbit (2 r + 0.05)
    assert scales[0] == 1.0 and np.isclose(scales[-1] * 0.3, 0.18 + params.pair_clearance_m)
    assert 0.18 + params.pair_clearance_m > 0.18 + 0.05
    assert len(scales_for(FORMATIONS["column"].slots_for(1), 0.09, params)) == params.scale_steps


def test_chooser_goes_down_at_once_and_up_only_after_the_hold():
    # Heading east along y = 1.5 towards the corridor: the row must become a column before it.
    space = FreeSpace(CORRIDOR, 0.09)
    path = WaypointPath([(0.4, 1.5), (3.6, 1.5)], 0.12)  # stops at x = 3.6 after 26.7 s
    chooser = FormationChooser(space, path)
    cs = candidate_set(FORMATIONS, ["row", "column"], 5, 0.09, space)
    row = Candidate("row", 1.0, 0)
    assert chooser.decide(0.0, cs, row) is None  # the corridor is beyond 2 horizons' reach
    t_switch = next(t for t in np.arange(0.0, 20.0, 0.2) if chooser.decide(t, cs, row))
    target_x = 0.4 + 0.12 * t_switch
    # Switched while the row's outer slots were still a horizon and more from the flank.
    assert 2.4 - target_x > 0.12 * space.params.horizon_s
    got = chooser.decide(t_switch, cs, row)
    assert got is not None and got.formation == "column"
    # Past the corridor, the row fits again: up only after hold_s of fitting, robots clear.
    col = got
    clear = np.array([[3.5, 1.5]])
    t0 = 40.0
    assert chooser.decide(t0, cs, col, robots=clear) is None
    assert chooser.decide(t0 + 1.0, cs, col, robots=clear) is None
    up = chooser.decide(t0 + space.params.hold_s, cs, col, robots=clear)
    assert up is not None and up.formation == "row"
    # A robot still in the passage holds the column.
    chooser2 = FormationChooser(space, path)
    stuck = np.array([[3.5, 1.5], [2.6, 1.5]])
    for t in np.arange(t0, t0 + 5.0, 0.2):
        assert chooser2.decide(float(t), cs, col, robots=stuck) is None


def test_longest_unfit_finds_the_longest_stretch_with_no_candidate():
    times = np.arange(10) * 0.5
    intr = np.array([[1, 1, -1, 1, 1, 1, 1, -1, -1, 1],
                     [1, -1, -1, 1, 1, 1, 1, 1, -1, 1]], dtype=float)
    assert longest_unfit(intr, times) == (3, 7)
    assert longest_unfit(-np.abs(intr), times) is None


def test_chooser_waits_for_the_team_to_settle_before_going_up():
    # Past the corridor the row fits again, but the team is still re-forming: no switch up
    # (a switch begun before the last one ended made edge missions flap, never settled).
    space = FreeSpace(CORRIDOR, 0.09)
    path = WaypointPath([(0.4, 1.5), (3.6, 1.5)], 0.12)
    chooser = FormationChooser(space, path)
    cs = candidate_set(FORMATIONS, ["row", "column"], 5, 0.09, space)
    col, clear = Candidate("column", 1.0, -1), np.array([[3.5, 1.5]])
    for t in np.arange(40.0, 50.0, 0.2):
        assert chooser.decide(float(t), cs, col, robots=clear, settled=False) is None
    assert chooser.decide(50.0, cs, col, robots=clear) is None  # the hold starts now
    up = chooser.decide(50.0 + space.params.hold_s, cs, col, robots=clear)
    assert up is not None and up.formation == "row"


def _fixed_verdict(chooser, cs, worst, lasting, now=None):
    """The chooser's look-ahead replaced by a verdict of given intrusions (m), per rank."""
    worst, lasting = np.array(worst, float), np.array(lasting, float)
    now = worst - 1.0 if now is None else np.array(now, float)
    chooser.verdict = lambda *a, **k: Verdict(cs.candidates, worst, now, lasting)


def test_chooser_leaves_a_shape_that_no_longer_fits_for_the_one_that_lasts():
    # Flying B@1 (rank 1), which will not fit; A@1 (rank 0, more preferred) fits only the next
    # horizon, B@0.8 (rank 2) both: B@0.8 is taken. Before, A was (a wedge went to a column
    # that fitted 10 s, and came back 5 s later).
    space = FreeSpace(ARENA, 0.09)
    chooser = FormationChooser(space, WaypointPath([(0.4, 1.5), (3.6, 1.5)], 0.12))
    cands = (Candidate("A", 1.0, 0), Candidate("B", 1.0, 1), Candidate("B", 0.8, 2))
    cs = CandidateSet(cands, np.zeros((3, 1, 2)))
    _fixed_verdict(chooser, cs, worst=[-0.1, 0.05, -0.1], lasting=[0.2, 0.1, -0.05])
    got = chooser.decide(10.0, cs, cands[1])
    assert got == cands[2]
    # with nothing lasting, of those that fit the horizon the one closest to lasting (before:
    # A@1, the first that fitted the horizon, gone a few steps later)
    _fixed_verdict(chooser, cs, worst=[-0.1, 0.05, -0.1], lasting=[0.2, 0.1, 0.05])
    assert chooser.decide(10.2, cs, cands[1]) == cands[2]
    # ... and the more preferred when it is within closest_tol_m of the closest
    tol = space.params.closest_tol_m
    _fixed_verdict(chooser, cs, worst=[-0.1, 0.05, -0.1],
                   lasting=[0.05 + tol / 2, 0.1, 0.05])
    assert chooser.decide(10.4, cs, cands[1]) == cands[0]


def test_chooser_keeps_a_shape_within_the_hysteresis():
    space = FreeSpace(ARENA, 0.09)
    chooser = FormationChooser(space, WaypointPath([(0.4, 1.5), (3.6, 1.5)], 0.12))
    cands = (Candidate("B", 1.0, 0), Candidate("B", 0.8, 1))
    cs = CandidateSet(cands, np.zeros((2, 1, 2)))
    keep = space.params.keep_m
    _fixed_verdict(chooser, cs, worst=[keep / 2, -0.1], lasting=[keep / 2, -0.1])
    assert chooser.decide(10.0, cs, cands[0]) is None
    _fixed_verdict(chooser, cs, worst=[2 * keep, -0.1], lasting=[2 * keep, -0.1])
    assert chooser.decide(10.2, cs, cands[0]) == cands[1]


def test_near_the_edge_a_wide_wedge_goes_to_the_spacing_that_fits_in_one_switch():
    # The hard sweep's mission 199: five robots in a wedge on a circle 1.065 m round the
    # centre of a 4 x 3 m arena, its outer slots nearing the edge. No candidate fits two
    # horizons; before, the first that fitted one was taken, and the wedge went down a
    # spacing step about every half second (1.0, 0.90, 0.79, 0.69, 0.59, then a column at
    # 1.0 and down again: 13 switches in 60 s). Now the one closest to lasting is taken at
    # once: from 16 s to 30 s, one switch per formation.
    space = FreeSpace(ARENA, 0.09)
    path = CirclePath((2.0, 1.5), 1.065, 0.109)
    specs = {"wedge": FormationSpec("wedge", "wedge", 0.3),
             "column": FormationSpec("column", "column", 0.3),
             "echelon": FormationSpec("echelon", "echelon", 0.3)}
    chooser = FormationChooser(space, path)
    cs = candidate_set(specs, ["wedge", "column", "echelon"], 5, 0.09, space)
    flying, switches = Candidate("wedge", 1.0, 0), []
    for t in np.arange(16.0, 30.0, space.params.period_s):
        got = chooser.decide(float(t), cs, flying, settled=False)
        if got is not None:
            switches.append((round(float(t), 1), got.formation, round(got.scale, 2)))
            flying = got
    formations = [f for _, f, _ in switches]
    assert switches and switches[0][1] == "wedge" and switches[0][2] < 0.7, switches
    assert len(switches) == len(set(formations)) <= 2, switches


def test_verdicts_along_a_flight_are_a_fresh_weighing_of_their_instants():
    """The chooser keeps each grid instant's intrusions from call to call: along a flight
    (calls 0.2 s apart, a post put down, a robot lost and then back) every verdict is, bit
    for bit, what weighing all its instants afresh gives, and a call weighs the present and
    at most one new instant unless the map or the lost robots changed."""
    arena = ArenaConfig(0.0, 0.0, 4.0, 3.0, obstacles=(CircleObstacle(2.15, 1.74, 0.08),),
                        walls=CORRIDOR.walls, corridors=CORRIDOR.corridors)
    space = FreeSpace(arena, 0.09)
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6)], 0.12)
    chooser = FormationChooser(space, path)
    cs = candidate_set(FORMATIONS, ["row", "column"], 5, 0.09, space)
    p = space.params
    weighed: list[int] = []
    weigh = space.weigh
    space.weigh = lambda targets, *a: weighed.append(len(targets)) or weigh(targets, *a)
    for i in range(150):
        t = 0.2 * i + 0.03  # never an instant exactly one horizon ahead
        if i == 40:
            space.add_circle(2.0, 1.3, 0.1)
        lost = np.array([[1.5, 1.6]]) if 60 <= i < 80 else None
        v = chooser.verdict(t, cs, lost)
        times = chooser.sample_times(t)
        assert times[0] == t and len(times) == p.lasting * (p.samples - 1) + 1
        assert np.all(np.diff(times) > 0) and times[-1] <= t + p.lasting * p.horizon_s
        intr = weigh(target_samples(path, times), cs.offsets, lost)
        assert same(v.now_m, intr[:, 0])
        assert same(v.worst_m, intr[:, times <= t + p.horizon_s].max(axis=1))
        assert same(v.lasting_m, intr.max(axis=1))
        changed = i in (0, 40, 60, 80)
        assert weighed[-1] == len(times) if changed else weighed[-1] <= 2
