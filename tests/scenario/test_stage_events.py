"""The avoidance stage's resolutions reach the run's log (summary.json's `deadlocks`) beside
the supervisor's, in the fast dry run (held time, deterministic)."""

import json

from nxtform.cli import main

MISSION = "tests/scenario/missions/post_by_the_edge.yaml"


def test_a_cornered_robot_and_the_breakers_flip_are_resolutions_in_the_summary(tmp_path):
    # r1 (robot 0) is led into the gap between a post and the arena's edge: cornered at
    # 17.9 s it drives out along its way out, and at 19.6 s the breaker flips its side.
    out = tmp_path / "run"
    code = main(["fly", "--mission", MISSION, "--seed", "96", "--duration", "21", "--dry-run",
                 "--sim", "direct", "--fast", "--quiet", "--out", str(out)])
    assert code == 0
    lines = [(d["t_s"], d["detail"]) for d in json.loads(
        (out / "summary.json").read_text())["deadlocks"]]
    assert lines[:2] == [
        (17.9, "robot 0 cornered against 2 obstacles: drives out along its way out"),
        (19.567, "robot 0 held 90 ticks by the safety filter without progress: passes its "
                 "obstacles the other way"),
    ]
