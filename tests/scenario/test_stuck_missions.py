"""Robots that used to be left stuck, end to end in the fast dry run (held time, deterministic)."""

import json

import pytest

from nxtform.cli import main


def fly(tmp_path, *args):
    out = tmp_path / "run"
    code = main(["fly", *args, "--dry-run", "--sim", "direct", "--fast", "--quiet",
                 "--out", str(out)])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_robot_restored_behind_a_wall_is_routed_through_the_passage(tmp_path):
    # Scenario 87 of the hard sweep: r3, restored on the near side of the wall after the team
    # went through, stood at the wall's face 1 m from its slot to the end (RMS 51 cm, three
    # switches, the recovery and both re-joins never settled). Routed round the wall, it
    # goes through the passage and the team settles.
    s = fly(tmp_path, "--mission", "tests/scenario/missions/corridor_double_loss.yaml",
            "--seed", "87")
    assert s["collisions"] == 0
    settles = s["switch_time_s"] + s["recovery_time_s"] + s["rejoin_time_s"]
    assert len(s["rejoin_time_s"]) == 2 and settles and None not in settles
    assert s["closest_to_slots_after_last_event_m"] < 0.05
    assert s["formation_rms_m"] < 0.10


@pytest.mark.slow
def test_robot_parking_backwards_beside_a_wall_reaches_its_slot(tmp_path):
    # Scenario 133: the column's last slot is inside the passage when the path ends; its
    # robot, facing away, reverses onto it. The wall field bent the heading it reverses on as
    # if it drove forwards (along the wall), so it stood 7.8 cm off its slot from 24 s to the
    # end (stuck, the switch never settled). Bent on the way it travels, it parks.
    s = fly(tmp_path, "--mission", "tests/scenario/missions/corridor_park.yaml", "--seed", "133")
    assert s["collisions"] == 0
    assert s["switch_time_s"] and None not in s["switch_time_s"]
    assert s["closest_to_slots_after_last_event_m"] < 0.05
