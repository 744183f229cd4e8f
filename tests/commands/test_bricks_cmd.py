"""`nxtform bricks`: the table against mock bricks, and bad input as one line + exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from nxtform.cli import main
from nxtform.config import load_fleet

FLEET = Path(__file__).resolve().parents[2] / "configs" / "fleet.yaml"


def test_dry_run_lists_every_brick_up_with_battery_and_round_trip(capsys):
    assert main(["bricks", "--fleet", str(FLEET), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in out if line[:1] == "r" and not line.startswith("robot")]
    fleet = load_fleet(FLEET)
    assert [r[0] for r in rows] == fleet.names()
    for r in rows:
        assert r[2] == "up" and r[3] == "7800" and r[5] == "yes"
        assert float(r[4]) >= 1000 / 13 - 1  # the mock's Bluetooth round trip, never less
    assert out[-1] == f"{len(fleet.robots)} of {len(fleet.robots)} up"


def test_mock_bricks_without_dry_run_is_bad_input(tmp_path, capsys):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "robots:\n"
        "  - {name: m1, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        "     brick: 'mock:m1', wheel_radius_m: 0.028, track_m: 0.12}\n"
    )
    assert main(["bricks", "--fleet", str(fleet)]) == 2
    err = capsys.readouterr().err
    assert "robot m1" in err and "--dry-run" in err and len(err.strip().splitlines()) == 1


def test_missing_fleet_file_and_bad_timeout(tmp_path, capsys):
    assert main(["bricks", "--fleet", str(tmp_path / "none.yaml"), "--dry-run"]) == 2
    assert "none.yaml: file not found" in capsys.readouterr().err
    assert main(["bricks", "--fleet", str(FLEET), "--timeout", "0"]) == 2
    assert "--timeout" in capsys.readouterr().err


def test_unreachable_device_is_shown_down(tmp_path, capsys):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "robots:\n"
        f"  - {{name: far, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        f"     brick: '{tmp_path / 'rfcomm9'}', wheel_radius_m: 0.028, track_m: 0.12}}\n"
    )
    assert main(["bricks", "--fleet", str(fleet), "--timeout", "0.6"]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("far"))
    assert " down " in row and "BrickNotFoundError" not in row
    assert f"no device file {tmp_path / 'rfcomm9'} (ENOENT): " in row and "rfcomm bind" in row
    assert out.splitlines()[-1] == "0 of 1 up"


@pytest.mark.parametrize("bad", ["--timeout=-1", "--timeout=nan"])
def test_timeout_must_be_positive(bad, capsys):
    assert main(["bricks", "--fleet", str(FLEET), bad]) == 2
