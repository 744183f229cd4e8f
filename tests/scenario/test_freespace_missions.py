"""The free-space look-ahead end to end, in the fast dry run (held time, deterministic)."""

import itertools
import json
import re
from pathlib import Path

import pytest

from nxtform.cli import main


def fly(tmp_path, *args):
    out = tmp_path / "run"
    code = main(["fly", *args, "--dry-run", "--sim", "direct", "--fast", "--quiet",
                 "--out", str(out)])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize(("formation", "robots", "path"),
                         [("wedge", 6, "circle"), ("line_abreast", 5, "figure8")])
def test_off_arena_formation_shrinks_and_reaches_formation(tmp_path, formation, robots, path):
    # At full spacing the outer slots leave the arena (before the look-ahead: RMS 34-83 cm,
    # never settled); the look-ahead flies the formation at the spacing the arena leaves.
    s = fly(tmp_path, "--formation", formation, "--robots", str(robots), "--path", path,
            "--duration", "60")
    assert s["collisions"] == 0
    assert s["formation_switches"], "the look-ahead never changed the shape"
    assert all("look-ahead" in sw["detail"] for sw in s["formation_switches"])
    # Every switch begun more than 15 s before the end settled (every robot within 2 cm).
    settled = [d for d, sw in zip(s["switch_time_s"], s["formation_switches"], strict=True)
               if sw["t_s"] < 45.0]
    assert settled and all(d is not None for d in settled)
    assert s["formation_rms_m"] < 0.10
    # the stretches flown: one a switch, end to end over the flight, the first the planned shape
    flown = s["formations_flown"]
    assert len(flown) == len(s["formation_switches"]) + 1
    assert flown[0]["from_s"] == 0.0 and flown[0]["formation"] == formation
    assert [f["from_s"] for f in flown[1:]] == [sw["t_s"] for sw in s["formation_switches"]]
    assert all(a["to_s"] == b["from_s"] for a, b in itertools.pairwise(flown))
    assert flown[-1]["to_s"] == pytest.approx(60.0, abs=0.05)
    assert any(f["spacing"] < 1.0 for f in flown)


@pytest.mark.slow
def test_row_through_corridor_with_post_reaches_formation(tmp_path):
    # Without the deadlock rule two robots were left beside the corridor's walls, 1 m from
    # their slots (RMS 62 cm, the switch never settled): the rule finds them and they rejoin
    # their routes through the passage, each resolution a line of the summary's `deadlocks`.
    s = fly(tmp_path, "--mission", "tests/scenario/missions/corridor_post.yaml")
    assert s["collisions"] == 0
    # (the avoidance stage's breaker and escape log theirs there too: "held ... ticks", ...)
    assert any("stalled" in d["detail"] for d in s["deadlocks"])
    assert all(d is not None for d in s["switch_time_s"])
    assert s["closest_to_slots_after_last_event_m"] < 0.05
    assert s["formation_rms_m"] < 0.10
    # each robot's time kept off its slot: a robot named in a stall was stuck the rule's window
    # (4 s) for each stall; the safety filter held some of them on the way through the mouth
    stuck = s["time_stuck_s"]
    named = {int(m) for d in s["deadlocks"] for m in re.findall(r"robot (\d+) stalled",
                                                                  d["detail"])}
    assert named and all(stuck[f"r{i + 1}"] >= 4.0 for i in named)
    assert all(v % 4.0 == 0.0 for v in stuck.values())
    assert set(s["time_pinned_s"]) == set(stuck) == set(s["time_held_by_filter_s"])
    assert max(s["time_held_by_filter_s"].values()) > 0.0


def test_formation_no_allowed_shape_can_fly_is_refused(tmp_path, capsys):
    mission = tmp_path / "m.yaml"
    mission.write_text("robots: 6\nformation: line_abreast\nformations: [line_abreast]\n"
                       "path: circle\n")
    code = main(["fly", "--mission", str(mission), "--dry-run", "--sim", "direct", "--fast",
                 "--quiet", "--out", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(mission) in err[0]
    assert "formations: none of line_abreast fits" in err[0]
    assert "path arc" in err[0] and "m outside the free space" in err[0]
    assert not (tmp_path / "run" / "summary.json").exists()


def test_formations_list_names_known_formations(tmp_path, capsys):
    mission = tmp_path / "m.yaml"
    mission.write_text("robots: 4\nformations: [wedge, blob]\n")
    code = main(["fly", "--mission", str(mission), "--dry-run", "--sim", "direct", "--fast",
                 "--quiet", "--out", str(tmp_path / "run")])
    assert code == 2
    assert "formations: expected names from" in capsys.readouterr().err


def test_the_missions_formations_list_is_what_the_supervisor_picks_from(tmp_path):
    # The corridor mission with a diamond allowed and no column: the wedge gives way to the
    # diamond at the mouth, not to the corridor_formation default (a column).
    mission = tmp_path / "m.yaml"
    text = Path("configs/missions/corridor.yaml").read_text(encoding="utf-8")
    mission.write_text(text.replace("corridor_formation: column", "formations: [wedge, diamond]"))
    s = fly(tmp_path, "--mission", str(mission))
    shapes = {part.split("@")[0] for sw in s["formation_switches"]
              for part in sw["detail"].split(" (")[0].split(" -> ")}
    assert "diamond" in shapes and shapes <= {"wedge", "diamond"}, s["formation_switches"]
    assert s["collisions"] == 0 and all(d is not None for d in s["switch_time_s"])
