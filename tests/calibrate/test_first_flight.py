"""`nxtform calibrate motors --check`, the first-flight wiring check, in the dry run: one held
world process with six robots, each built with a different mistake (`--wiring`), must have
each mistake named; the motors stand still afterwards; `--write-fix` writes what the fleet
file can say and keeps the rest of it; bad input is one line, exit 2."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from nxtform.calibrate.first_flight import CheckPlan, run_check
from nxtform.calibrate.fleet_edit import apply_fleet_fix
from nxtform.calibrate.held_rig import held_world_rig
from nxtform.calibrate.motor_sweep import SweepPlan
from nxtform.calibrate.wiring import classify
from nxtform.cli import main
from nxtform.commands.calibrate import dry_run_starts
from nxtform.config import ConfigError, load_arena, load_fleet

ROOT = Path(__file__).resolve().parents[2]
FLEET = ROOT / "configs/fleet.yaml"
ARENA = ROOT / "configs/arena.yaml"
CAMERA = ROOT / "calibration/camera.yaml"
WIRING = "r1=unplugged-left,r2=swapped,r3=left-reversed,r4=marker-rot-90,r5=off,r6=both-reversed"


def check(*args: str) -> int:
    return main(["calibrate", "motors", "--check", "--dry-run", "--quiet", "--arena",
                 str(ARENA), "--camera", str(CAMERA), *args])


def test_each_injected_mistake_is_named_and_the_motors_stop_after():
    fleet, arena = load_fleet(FLEET), load_arena(ARENA)
    starts = dry_run_starts(fleet, arena, SweepPlan((CheckPlan().power,)))
    with held_world_rig("check", fleet, arena, starts, CAMERA, CheckPlan(), 1, WIRING) as rig:
        observations = run_check(rig, fleet, CheckPlan())
        assert rig.ask is not None
        status = rig.ask({"cmd": "status"})
    v = {o.name: classify(o) for o in observations}
    for verdict in v.values():
        print(f"\n{verdict.line()}  [marker {verdict.marker_yaw_deg}]")
    assert v["r1"].dead_ports == ("B",) and len(v["r1"].findings) == 1
    assert v["r2"].swapped and v["r2"].fleet_fix == {"left_port": "C", "right_port": "B"}
    assert len(v["r2"].findings) == 1
    assert v["r3"].reversed_left and not v["r3"].reversed_right and not v["r3"].swapped
    assert len(v["r3"].findings) == 1 and v["r3"].fleet_fix == {}
    assert abs(v["r4"].marker_yaw_deg - 90) < 5 and len(v["r4"].findings) == 1
    assert "turned 9" in v["r4"].findings[0] and "counter-clockwise from" in v["r4"].findings[0]
    assert set(v["r4"].fleet_fix) == {"marker_yaw_deg"}
    assert abs(v["r4"].fleet_fix["marker_yaw_deg"] - 90) < 5 and not v["r4"].on_robot
    assert v["r5"].no_link and len(v["r5"].findings) == 1
    assert v["r6"].reversed_left and v["r6"].reversed_right and not v["r6"].swapped
    assert v["r6"].fleet_fix == {"motor_direction": -1} and len(v["r6"].findings) == 1
    for name in ("r1", "r2", "r3", "r6"):  # the marker is mounted straight on these
        assert abs(v[name].marker_yaw_deg) < 5, (name, v[name].marker_yaw_deg)
    assert all(p == [0.0, 0.0] for p in status["power"]), status["power"]


def test_a_fleet_built_right_is_ok_and_write_fix_writes_the_fleet_file(tmp_path, capsys):
    assert check("--robots", "r1,r2") == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("r1: ok") and out[1].startswith("r2: ok"), out
    assert out[-1] == "2 of 2 robots ok"

    fleet = tmp_path / "fleet.yaml"
    shutil.copy(FLEET, fleet)
    code = check("--fleet", str(fleet), "--robots", "r2,r3,r6", "--write-fix",
                 "--inject-wiring", "r2=swapped,r3=right-reversed,r6=both-reversed")
    out = capsys.readouterr().out
    assert code == 1
    before, after = FLEET.read_text(), fleet.read_text()
    fixed = yaml.safe_load(after)["robots"]
    assert (fixed[1]["left_port"], fixed[1]["right_port"]) == ("C", "B")
    assert fixed[5]["motor_direction"] == -1
    assert fixed[2] == yaml.safe_load(before)["robots"][2]  # one reversed: not in the file
    assert after.splitlines()[:6] == before.splitlines()[:6]  # its comments are kept
    assert sum(a != b for a, b in zip(before.splitlines(), after.splitlines(), strict=True)) == 2
    assert Path(str(fleet) + ".bak").read_text() == before
    assert f"wrote {fleet}: r2 left_port: C, right_port: B" in out
    assert f"wrote {fleet}: r6 motor_direction: -1" in out
    assert "not in any file, to fix on the robot: r3" in out
    assert "r3: right motor reversed" in out


def test_a_turned_marker_is_written_as_its_angle_and_then_checks_ok(tmp_path, capsys):
    fleet = tmp_path / "fleet.yaml"
    shutil.copy(FLEET, fleet)
    turned = ["--fleet", str(fleet), "--robots", "r4", "--inject-wiring", "r4=marker-rot-90"]
    assert check(*turned, "--write-fix") == 1
    out = capsys.readouterr().out
    yaw = yaml.safe_load(fleet.read_text())["robots"][3]["marker_yaw_deg"]
    assert abs(yaw - 90) < 5 and f"wrote {fleet}: r4 marker_yaw_deg: {yaw:g}" in out, out
    assert "not in any file" not in out
    # The tracker turns r4's heading back by it: the same robot now checks ok.
    assert check(*turned) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("r4: ok") and "marker" in line, line
    measured = float(line.split("marker ")[1].split(" deg")[0])
    assert abs(measured) < 2.0, line


@pytest.mark.parametrize(("args", "message"), [
    (["--inject-wiring", "r9=swapped"], "--inject-wiring: 'r9=swapped': no robot 'r9'"),
    (["--inject-wiring", "r1=crossed"], "--inject-wiring: 'r1=crossed': unknown mistake"),
    (["--check-power", "0"], "--check-power/--check-hold: power: expected a whole number"),
])
def test_bad_check_input_is_one_line_exit_2(capsys, args, message):
    assert check(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_inject_wiring_and_write_fix_need_the_check(capsys):
    assert main(["calibrate", "motors", "--inject-wiring", "r1=off", "--check"]) == 2
    assert "expected --dry-run with it" in capsys.readouterr().err
    assert main(["calibrate", "motors", "--dry-run", "--write-fix"]) == 2
    assert "expected --check with them" in capsys.readouterr().err


# ------------------------------------------------------------------------ the fleet file's fix

BLOCK = """\
# my robots
robots:
- name: a   # the red one
  marker_id: 1
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:a
  wheel_radius_m: 0.028
  track_m: 0.12
- name: b
  marker_id: 2
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:b
  left_port: B   # as built
  right_port: C
  wheel_radius_m: 0.028
  track_m: 0.12
"""


def test_fix_in_a_block_file_keeps_comments_and_adds_missing_keys(tmp_path):
    p = tmp_path / "fleet.yaml"
    p.write_text(BLOCK)
    backup = apply_fleet_fix(p, {"a": {"left_port": "C", "right_port": "B"},
                                 "b": {"left_port": "C", "right_port": "B",
                                       "motor_direction": -1}})
    text = p.read_text()
    assert backup is not None and backup.read_text() == BLOCK
    assert "# my robots" in text and "# the red one" in text and "# as built" in text
    assert "  left_port: C   # as built\n  right_port: B\n" in text
    fleet = load_fleet(p)
    a, b = fleet.by_name("a"), fleet.by_name("b")
    assert (a.left_port, a.right_port, a.motor_direction) == ("C", "B", 1)
    assert (b.left_port, b.right_port, b.motor_direction) == ("C", "B", -1)


def test_fix_refuses_an_unknown_robot_and_leaves_the_file(tmp_path):
    p = tmp_path / "fleet.yaml"
    p.write_text(BLOCK)
    with pytest.raises(ConfigError, match="no robot z to fix: not changed"):
        apply_fleet_fix(p, {"z": {"left_port": "C"}})
    assert p.read_text() == BLOCK and apply_fleet_fix(p, {"a": {}}) is None


def test_calibrate_help_is_for_users_with_every_default():
    """`calibrate --help` and each target's: no developer notes, every option explained, and
    every option with a default says it."""
    import argparse

    from nxtform.cli import build_parser

    parser = build_parser()
    cal = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
               ).choices["calibrate"]
    assert "register_" not in cal.format_help() and "dry_run_rig" not in cal.format_help()
    targets = next(a for a in cal._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(targets) == {"intrinsics", "floor", "motors"}
    for name, p in targets.items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.dest)
            if a.default not in (None, False):
                assert "default" in a.help, (name, a.dest, a.help)
