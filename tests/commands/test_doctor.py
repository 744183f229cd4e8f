"""`nxtform doctor`: every row ok against the simulated world, a fake lab root, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support import slack

from nxtform.bringup.lab import DoctorOptions, Probes, lab_rows
from nxtform.bringup.rows import System
from nxtform.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def in_repo(monkeypatch):
    monkeypatch.chdir(REPO)  # the command's default files are relative to the checkout


def overload_excuses() -> set[str]:
    """The rows an overloaded machine may fail, and rightly: the world's frame rate measured
    under its minimum ("camera opens": "the machine is overloaded: see uptime"). None on a
    machine with CPU to spare (CPU pressure, measured after the run, under 50 %)."""
    return {"camera opens"} if slack() > 1.0 else set()


def test_dry_run_prints_every_row_ok(in_repo, capsys):
    code = main(["doctor", "--dry-run"])
    out = capsys.readouterr().out.splitlines()
    rows = out[2:-1]
    checks = {line[:21].strip(): line[21:].split()[0] for line in rows}
    failed = {name for name, state in checks.items() if state != "ok"}
    if failed:
        assert failed <= overload_excuses(), out
        assert code != 0 and any("the machine is overloaded" in line for line in rows)
    else:
        assert code == 0 and out[-1] == f"all {len(rows)} ok"
    for name in ("python rfcomm", "bluetooth adapters", "rfcomm devices", "nxt on usb",
                 "brick r1", "brick r6", "camera devices", "camera opens", "camera calibration",
                 "motor calibration", "realtime scheduling", "nice priority"):
        assert name in checks
    assert any("firmware 1.29 (protocol 1.124), lease (0x21) yes" in line for line in rows)


def test_dry_run_json_for_a_fleet_file_of_one_robot(in_repo, capsys, tmp_path):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("robots:\n  - {name: a, marker_id: 7, marker_size_m: 0.08, "
                     "marker_height_m: 0.12, brick: 'mock:a', wheel_radius_m: 0.028, "
                     "track_m: 0.12}\n")
    motors = tmp_path / "motors.yaml"
    motors.write_text("motors:\n  a:\n    left: {gain_dps_per_power: 11.0, deadband_power: 8.0}"
                      "\n    right: {gain_dps_per_power: 11.0, deadband_power: 8.0}\n")
    code = main(["doctor", "--dry-run", "--json", "--fleet", str(fleet), "--motors",
                 str(motors)])
    doc = json.loads(capsys.readouterr().out)
    failed = {r["check"] for r in doc["rows"] if not r["ok"]}
    assert doc["dry_run"] and (code == 0) == doc["ok"] == (not failed)
    assert failed <= overload_excuses(), doc["rows"]
    assert [r["check"] for r in doc["rows"] if r["check"].startswith("brick")] == ["brick a"]


def test_lab_on_a_fake_root_reports_what_to_do(tmp_path):
    root = tmp_path / "root"
    (root / "dev").mkdir(parents=True)
    (root / "dev" / "rfcomm0").symlink_to("/dev/null")
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("robots:\n  - {name: a, marker_id: 7, marker_size_m: 0.08, "
                     "marker_height_m: 0.12, brick: /dev/rfcomm0, wheel_radius_m: 0.028, "
                     "track_m: 0.12}\n")
    o = DoctorOptions(fleet=fleet, arena=REPO / "configs" / "arena.yaml",
                      camera=REPO / "calibration" / "camera.yaml",
                      camera_device=tmp_path / "none.yaml", motors=tmp_path / "none.yaml",
                      timeout_s=1.0)
    probes = Probes(try_realtime=lambda: True, try_nice=lambda: True,
                    connectors={"a": lambda: (_ for _ in ()).throw(OSError(5, "EIO"))})
    rows = {r.check: r for r in lab_rows(o, System(root=root, euid=0, environ={}), probes)}
    assert rows["rfcomm devices"].ok
    assert not rows["bluetooth adapters"].ok  # /dev/rfcomm0 needs an adapter
    assert not rows["brick a"].ok and "answered wrongly" in rows["brick a"].detail
    assert not rows["camera devices"].ok and not rows["camera opens"].ok
    assert not rows["camera calibration"].ok  # the shipped file is the dry run's camera
    assert not rows["motor calibration"].ok and rows["realtime scheduling"].ok


def test_lab_exit_code_is_1_when_something_needs_doing(in_repo, tmp_path, capsys):
    (tmp_path / "dev").mkdir()
    assert main(["doctor", "--root", str(tmp_path), "--timeout", "1"]) == 1
    out = capsys.readouterr().out
    assert "need doing" in out.splitlines()[-1] and "mock:r1 is a simulated brick" in out


@pytest.mark.parametrize("args, words", [
    (["--fleet", "nope.yaml"], "nope.yaml: file not found"),
    (["--timeout", "0"], "--timeout: expected a number of seconds > 0"),
    (["--root", "/no/such/folder"], "--root /no/such/folder: not a folder"),
])
def test_bad_input_is_one_line_and_exit_2(in_repo, capsys, args, words):
    assert main(["doctor", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
