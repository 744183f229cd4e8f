"""`fly --max-speed`: no wheel of any robot is commanded faster than the cap, and the run still
completes; on held time (`--fast`), so the same ticks every run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from nxtform.cli import main
from nxtform.drive.diffdrive import MotorCalibration

ROOT = Path(__file__).resolve().parents[2]
TRACK_M = 0.12  # configs/fleet.yaml: every robot's
WHEEL_RADIUS_M = 0.028
# The telemetry's commands are written with 7 significant digits.
WRITTEN = 1e-6


def peak_wheel_speed(out: Path) -> float:
    """The fastest wheel speed over the floor (m/s) the run commanded: |v| + |w| * track / 2."""
    with (out / "telemetry.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    v = np.array([float(r["v_cmd"]) for r in rows])
    w = np.array([float(r["w_cmd"]) for r in rows])
    return float(np.max(np.abs(v) + np.abs(w) * TRACK_M / 2))


def peak_power_speed(out: Path, motors: MotorCalibration, names: list[str]) -> float:
    """The fastest wheel speed over the floor (m/s) the powers sent to the bricks ask for, by
    the motor calibration the run flew with: rounding to whole powers must not pass the cap."""
    with (out / "telemetry.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    peak = 0.0
    for i, name in enumerate(names):
        powers = np.array([[float(r["power_l"]), float(r["power_r"])] for r in rows
                           if r["robot"] == name])
        one = MotorCalibration(motors.gain_dps_per_power[i:i + 1].repeat(len(powers), 0),
                               motors.deadband_power[i:i + 1].repeat(len(powers), 0))
        peak = max(peak, float(np.abs(one.wheel_speeds(powers)).max()) * WHEEL_RADIUS_M)
    return peak


def fly(tmp_path: Path, name: str, *extra: str) -> tuple[int, Path]:
    out = tmp_path / name
    code = main(["fly", "--dry-run", "--fast", "--quiet", "--out", str(out), *extra])
    return code, out


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("NXTFORM_WORLD", raising=False)


def test_the_cap_holds_every_wheel_and_the_run_completes_sim_direct(tmp_path):
    cap = 0.15
    code, free = fly(tmp_path, "free", "--sim", "direct", "--duration", "20")
    assert code == 0
    assert peak_wheel_speed(free) > cap + 0.05  # without the cap the wheels go faster
    code, capped = fly(tmp_path, "capped", "--sim", "direct", "--duration", "20",
                       "--max-speed", str(cap))
    assert code == 0
    s = json.loads((capped / "summary.json").read_text())
    assert s["status"] == "completed" and s["ticks"] == 601
    peak = peak_wheel_speed(capped)
    assert peak <= cap + WRITTEN
    assert peak > cap - 0.005  # the cap is what held them, not a slow mission
    names = ["r1", "r2", "r3", "r4"]
    bricks = peak_power_speed(capped, MotorCalibration.nominal(4), names)
    assert cap - 0.01 < bricks <= cap


@pytest.mark.slow
def test_the_cap_holds_every_wheel_on_the_whole_loop(tmp_path):
    cap = 0.1
    code, capped = fly(tmp_path, "capped", "--duration", "6", "--max-speed", str(cap))
    assert code == 0
    s = json.loads((capped / "summary.json").read_text())
    assert s["status"] == "completed" and s["ticks"] == 181
    peak = peak_wheel_speed(capped)
    assert cap - 0.005 < peak <= cap + WRITTEN
    names = ["r1", "r2", "r3", "r4"]
    assert s["motors"] == "calibration/motors.yaml"
    motors = MotorCalibration.load(ROOT / "calibration/motors.yaml", names)
    bricks = peak_power_speed(capped, motors, names)
    assert cap - 0.01 < bricks <= cap
