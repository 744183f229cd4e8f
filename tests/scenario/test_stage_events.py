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


def test_the_breakers_flip_is_a_resolution_in_the_summary(tmp_path):
    # Plain mission 133: the filter holds r3 (robot 2) by the posts 90 ticks without progress,
    # and at 23.8 s the breaker flips its side; the supervisor then has it rejoin its route.
    s = fly_summary("flip_round_posts.yaml", 133, 25.0, tmp_path / "run")
    assert [(d["t_s"], d["detail"]) for d in s["deadlocks"]] == [
        (23.833, "robot 2 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
        (24.733, "robot 2 stalled, rejoins its route 8.0 s back"),
    ]


def test_the_pocket_by_a_post_no_longer_needs_the_stages_resolutions(tmp_path):
    # r2 (robot 1) in the pocket between a post and the lost r1: until session 16 it was
    # cornered at 27.3 s and flipped by the breaker at 29.2 s (docs/control.md §5b, "The
    # breaker counts what an obstacle holds"); held a second, it now drives the field's turn
    # at the speed once aligned and leaves, the supervisor's own rule speaking once.
    s = fly_summary("pocket_by_a_post.yaml", 27, 27.0, tmp_path / "run")
    assert [(d["t_s"], d["detail"]) for d in s["deadlocks"]] == [
        (24.8, "robot 2 stalled, rejoins its route 2.8 s back"),
        (28.967, "robot 1 stalled, its route is in sight (stall 1)"),
    ]


def test_a_robot_making_way_for_a_cornered_one_is_a_resolution_in_the_summary(tmp_path):
    # Hard mission 61's corridor mouth: at 19.8 s r5 (robot 4) is cornered against the posts
    # and drives out along its way out, and r7 (robot 6) backs off out of it.
    s = fly_summary("corridor_mouth_knot.yaml", 61, 22.0, tmp_path / "run")
    lines = [(d["t_s"], d["detail"]) for d in s["deadlocks"]]
    assert lines[5:8] == [
        (19.8, "robot 1 stalled, rejoins its route 14.8 s back"),
        (19.8, "robot 4 cornered against 2 obstacles: drives out along its way out"),
        (19.8, "robot 6 backs off out of a cornered robot's way out"),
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
