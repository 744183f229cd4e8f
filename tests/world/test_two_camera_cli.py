"""`python -m hw_mock --cameras FILE`: the cameras of a floor from a file of one's own (the
format of a run folder's cameras.json, calibrations relative to the file), instead of the run
folder's; a bad file is one line naming it, exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from nxtform.config import ArenaConfig, mock_fleet
from nxtform.scenario.wire import WorldScenario, write_scenario
from nxtform.scenario.world_file_cameras import RINGS_FILE, read_camera_rings
from nxtform.simlink.world import start_world, stop_world
from nxtform.vision.fusion_floor import row_of_cameras

ROOT = Path(__file__).resolve().parents[2]
FLOOR = ArenaConfig(0.0, 0.0, 8.0, 3.0)
STARTS = np.array([[1.5, 1.5, 0.0], [6.5, 1.5, 0.0]])


def cameras_file(folder: Path, calibrations: dict[str, str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "floor-cameras.json"
    path.write_text(json.dumps({"version": 1, "cameras": [
        {"name": n, "calibration": c} for n, c in calibrations.items()]}), encoding="utf-8")
    return path


def test_a_world_draws_the_cameras_of_the_file_given(tmp_path):
    cams = tmp_path / "cams"
    cams.mkdir()
    for k, calib in enumerate(row_of_cameras(FLOOR, 2)):
        calib.save(cams / f"cam{k}.yaml")
    f = cameras_file(cams, {"west": "cam0.yaml", "east": "cam1.yaml"})  # relative to the file
    run = tmp_path / "run"
    proc, info = start_world(WorldScenario("cli", mock_fleet(2), FLOOR, STARTS, 1), run,
                             ROOT / "calibration/camera.yaml", linger_s=2.0,
                             extra_args=("--cameras", str(f)))
    try:
        assert (run / RINGS_FILE).exists()
        rings = read_camera_rings(run)
        assert list(rings) == ["west", "east"] and rings["west"].shm == info.shm
        assert rings["east"].calibration == cams / "cam1.yaml"
        assert not (run / "cameras.json").exists()  # the file given, not the run folder's
    finally:
        stop_world(proc)


def test_a_bad_cameras_file_is_one_line_and_exit_2(tmp_path):
    scenario = write_scenario(tmp_path / "scenario.json",
                              WorldScenario("cli", mock_fleet(1), FLOOR, STARTS[:1], 1))
    f = cameras_file(tmp_path, {"a": "missing-a.yaml", "b": "missing-b.yaml"})
    r = subprocess.run([sys.executable, "-m", "hw_mock", "--scenario", str(scenario),
                        "--cameras", str(f), "--run-dir", str(tmp_path / "run")],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"{f}: camera a: calibration {tmp_path / 'missing-a.yaml'}: file not found" in r.stderr
