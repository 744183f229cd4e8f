"""The avoidance stage's resolutions reach the run's log (summary.json's `deadlocks`) beside
the supervisor's, in the fast dry run (held time, deterministic); and a post by the arena's
edge no longer needs them (docs/control.md §5b, "Posts against a wall")."""

import json
from pathlib import Path

from nxtform.cli import main

MISSIONS = Path("tests/scenario/missions")


def fly_summary(mission: str, seed: int, duration_s: float, out: Path) -> dict:
    """summary.json of a `fly --dry-run --sim direct --fast` flight of a mission here."""
    code = main(["fly", "--mission", str(MISSIONS / mission), "--seed", str(seed),
                 "--duration", str(duration_s), "--dry-run", "--sim", "direct", "--fast",
                 "--quiet", "--out", str(out)])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


def test_the_breakers_flips_are_resolutions_in_the_summary(tmp_path):
    # r2 (robot 1) stands in the pocket between a post and the lost r1, r3 (robot 2) beside
    # it: the breaker flips their sides at 25.4 and 25.9 s, the supervisor's own rule
    # speaking before them. r2 then turns the way the field sends it, under r1, and is no
    # longer cornered there (at 26.5 s it was, the filter's bias having turned it back each
    # time it turned out: tests/runtime/test_pocket_turn.py).
    s = fly_summary("pocket_by_a_post.yaml", 27, 27.0, tmp_path / "run")
    lines = [(d["t_s"], d["detail"]) for d in s["deadlocks"]]
    assert lines[:3] == [
        (24.8, "robot 2 stalled, rejoins its route 2.8 s back"),
        (25.433, "robot 1 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
        (25.933, "robot 2 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
    ]
    assert not [d for d in lines if d[0] < 30.0 and "cornered" in d[1]], lines


def test_a_cornered_robot_and_the_one_making_way_are_resolutions_in_the_summary(tmp_path):
    # Hard mission 61's corridor mouth: after the re-plan at 19.0 s, r5 (robot 4) is cornered
    # against the posts and drives out along its way out, r1 (robot 0) backing off out of it.
    s = fly_summary("corridor_mouth_knot.yaml", 61, 22.0, tmp_path / "run")
    lines = [(d["t_s"], d["detail"]) for d in s["deadlocks"]]
    assert lines[7:11] == [
        (19.033, "robots 1 stalled: slot assignment re-planned"),
        (19.467, "robot 0 stalled, rejoins its route 4.0 s back"),
        (19.533, "robot 4 cornered against 2 obstacles: drives out along its way out"),
        (19.533, "robot 0 backs off out of a cornered robot's way out"),
    ], lines


def test_the_post_by_the_edge_is_passed_on_its_open_side(tmp_path):
    # Plain mission 96's r1 took the 0.185 m gap between a post and the arena's edge, was
    # cornered there at 17.9 s and flipped round by the breaker at 19.6 s; now the field
    # passes the post on its open side and neither is needed.
    s = fly_summary("post_by_the_edge.yaml", 96, 24.0, tmp_path / "run")
    stage_lines = [d for d in s["deadlocks"]
                   if "cornered" in d["detail"] or "held 90 ticks" in d["detail"]]
    assert stage_lines == [], stage_lines
    # the safety filter keeps 3 cm from obstacles, less the pose noise of a few millimetres
    assert s["collisions"] == 0 and s["min_obstacle_clearance_m"] >= 0.025
