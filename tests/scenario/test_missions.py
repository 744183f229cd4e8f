"""Behaviours end to end in the fast dry run: corridor switching, obstacles, loss and recovery."""

import json
from pathlib import Path

import pytest

from nxtform.cli import main


def fly_mission(tmp_path, mission, *extra):
    out = tmp_path / "run"
    code = main(["fly", "--mission", str(mission), "--dry-run", "--sim", "direct",
                 "--fast", "--quiet", "--out", str(out), *extra])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_corridor_switches_to_column_and_back(tmp_path):
    s = fly_mission(tmp_path, "configs/missions/corridor.yaml")
    assert s["collisions"] == 0
    # The look-ahead: to a column (its spacing growing back as the path's start falls behind)
    # before the mouth, back to the wedge after it; every switch settled.
    shapes = [sw["detail"].split(" -> ")[1].split("@")[0] for sw in s["formation_switches"]]
    assert shapes[0] == "column" and shapes[-1] == "wedge" and "wedge" not in shapes[:-1]
    assert all(x is not None for x in s["switch_time_s"])
    # The walls leave 0.6 m: the wedge (1.2 m wide) would have hit them.
    assert s["min_obstacle_clearance_m"] >= 0.05
    assert s["closest_to_slots_after_last_event_m"] < 0.05


@pytest.mark.slow
def test_obstacle_field_keeps_clearance_and_rejoins(tmp_path):
    s = fly_mission(tmp_path, "configs/missions/obstacles.yaml")
    assert s["collisions"] == 0
    assert s["min_obstacle_clearance_m"] >= 0.03  # margin 0.05 less the pose noise and lag
    assert s["formation_rms_m"] < 0.05


@pytest.mark.slow
def test_lost_robot_team_reforms_and_takes_it_back(tmp_path):
    s = fly_mission(tmp_path, "configs/missions/loss_recovery.yaml")
    assert s["collisions"] == 0
    assert len(s["recovery_time_s"]) == 1 and s["recovery_time_s"][0] is not None
    assert s["recovery_time_s"][0] < 15
    assert s["closest_to_slots_after_last_event_m"] < 0.05
    rows = (tmp_path / "run" / "telemetry.csv").read_text().splitlines()
    r3 = [r.split(",") for r in rows[1:] if r.split(",")[1] == "r3"]
    # r3 is out of the formation while lost and in again at the end.
    assert any(float(r[0]) > 25 and r[2] == "0" for r in r3)
    assert r3[-1][2] == "1"


def test_wedge_allowed_alone_through_the_corridor_is_refused(tmp_path, capsys):
    # The same wedge with no other formation allowed (its own corridor formation): its outer
    # slots would be in the corridor's walls for seconds on end, so it is not flown at all.
    mission = tmp_path / "m.yaml"
    mission.write_text(
        Path("configs/missions/corridor.yaml").read_text().replace(
            "corridor_formation: column", "corridor_formation: wedge"
        ).replace("duration_s: 40", "duration_s: 20")
    )
    code = main(["fly", "--mission", str(mission), "--dry-run", "--sim", "direct", "--fast",
                 "--quiet", "--out", str(tmp_path / "run"), "--no-avoidance"])
    assert code == 2
    err = capsys.readouterr().err
    assert "formations: none of wedge fits" in err and "path arc" in err
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("formation: blob\n", "formation: expected one of"),
        ("events: [{at_s: 3, explode: r1}]\n", "events[0]: expected exactly one of switch"),
        ("events: [{at_s: 3, lose: r9}]\n", "events: expected a robot of the team"),
        ("events: [{at_s: 3, switch: blob}]\n", "events[0].switch: expected one of"),
        ("path: spiral\n", "path: expected one of circle, line, figure8"),
    ],
)
def test_mission_errors_name_the_key(tmp_path, capsys, text, message):
    mission = tmp_path / "m.yaml"
    mission.write_text("robots: 4\n" + text)
    code = main(["fly", "--mission", str(mission), "--dry-run", "--sim", "direct",
                 "--fast", "--quiet", "--out", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert str(mission) in err and message in err
