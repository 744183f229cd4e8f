"""A post closer to the arena's edge than a robot can pass is passed on its open side, in the
fast dry run (held time): plain mission 96's r1 used to take the gap, be cornered there at
17.9 s and be flipped round by the breaker at 19.6 s (docs/control.md §5b, "Posts against
a wall")."""

import json

from nxtform.cli import main

MISSION = "tests/scenario/missions/post_by_the_edge.yaml"


def test_the_post_by_the_edge_is_passed_on_its_open_side(tmp_path):
    out = tmp_path / "run"
    code = main(["fly", "--mission", MISSION, "--seed", "96", "--duration", "24", "--dry-run",
                 "--sim", "direct", "--fast", "--quiet", "--out", str(out)])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    stage_lines = [d for d in s["deadlocks"]
                   if "cornered" in d["detail"] or "held 90 ticks" in d["detail"]]
    assert stage_lines == [], stage_lines
    # the safety filter keeps 3 cm from obstacles, less the pose noise of a few millimetres
    assert s["collisions"] == 0 and s["min_obstacle_clearance_m"] >= 0.025
