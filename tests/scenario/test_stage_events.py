"""The avoidance stage's resolutions reach the run's log (summary.json's `deadlocks`) beside
the supervisor's, in the fast dry run (held time, deterministic)."""

import json

from nxtform.cli import main

MISSION = "tests/scenario/missions/pocket_by_a_post.yaml"


def test_a_cornered_robot_and_the_breakers_flip_are_resolutions_in_the_summary(tmp_path):
    # r2 (robot 1) stands in the pocket between a post and the lost r1: the breaker flips its
    # side at 25.4 s, and at 26.5 s it is cornered and drives out along its way out, r3
    # (robot 2) backing off out of it; the supervisor's own rule speaks between them.
    out = tmp_path / "run"
    code = main(["fly", "--mission", MISSION, "--seed", "27", "--duration", "27", "--dry-run",
                 "--sim", "direct", "--fast", "--quiet", "--out", str(out)])
    assert code == 0
    lines = [(d["t_s"], d["detail"]) for d in json.loads(
        (out / "summary.json").read_text())["deadlocks"]]
    assert lines[:5] == [
        (24.8, "robot 2 stalled, rejoins its route 2.8 s back"),
        (25.433, "robot 1 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
        (25.933, "robot 2 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
        (26.533, "robot 1 cornered against 2 obstacles: drives out along its way out"),
        (26.533, "robot 2 backs off out of a cornered robot's way out"),
    ]
