"""`nxtform calibrate floor` over several cameras: the dry run's synthetic floor twice as long,
seen by two cameras whose files have the intrinsics right and the pose anywhere; each camera's
pose is fitted to the reference markers it sees, one line a camera and the shared markers'
agreement printed, and each file rewritten with its pose. Bad input: one line, exit code 2."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from nxtform.cli import main
from nxtform.config import ArenaConfig
from nxtform.vision.calibration import CameraCalibration, default_camera
from nxtform.vision.fusion_floor import edge_markers, row_of_cameras

FLOOR = ArenaConfig(0.0, 0.0, 8.0, 3.0)


@pytest.fixture
def floor(tmp_path):
    """An 8 x 3 m arena with markers along both long edges; two cameras' files, wrong poses."""
    doc = {"bounds": {"min": [0.0, 0.0], "max": [8.0, 3.0]}, "reference_markers": [
        {"marker_id": m.marker_id, "centre": [m.x, m.y], "size_m": m.size_m}
        for m in edge_markers(FLOOR)]}
    arena = tmp_path / "arena.yaml"
    arena.write_text(yaml.safe_dump(doc), encoding="utf-8")
    wrong = default_camera()
    calibs = []
    for name, c in zip(("west", "east"), row_of_cameras(FLOOR, 2), strict=True):
        path = tmp_path / f"{name}.yaml"
        c.with_pose(wrong.rvec, wrong.tvec).save(path)
        calibs.append(path)
    return arena, calibs


def test_two_cameras_fitted_on_one_floor_and_their_agreement_reported(floor, capsys):
    arena, (west, east) = floor
    code = main(["calibrate", "floor", "--synthetic", "--calib", str(west), "--calib", str(east),
                 "--arena", str(arena), "--frames", "4"])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.splitlines()
    assert lines[0].startswith("camera west: markers 40, 41,") and "rms" in lines[0]
    assert lines[1].startswith("camera east: markers ")
    shared = dict((int(k), float(v)) for k, v in
                  re.findall(r"(\d+) ([\d.]+) mm apart", lines[2]))
    assert lines[2].startswith("seen by several cameras: ") and len(shared) >= 4
    assert max(shared.values()) < 2.0, shared
    # the files now hold the poses the cameras have (the simulator's row), within a centimetre
    for path, true in zip((west, east), row_of_cameras(FLOOR, 2), strict=True):
        got = CameraCalibration.load(path)
        assert np.linalg.norm(got.centre - true.centre) < 0.01, (path, got.centre)
        assert re.search(rf"camera {path.stem} at .* mm from the simulated camera\); wrote "
                         rf"{re.escape(str(path))}", out)


def test_one_camera_is_calibrated_as_before(tmp_path, capsys):
    out = tmp_path / "cam.yaml"
    code = main(["calibrate", "floor", "--synthetic", "--calib", "calibration/camera.yaml",
                 "--out", str(out), "--frames", "3"])
    text = capsys.readouterr().out
    assert code == 0 and "reference markers used: 40, 41, 42, 43, 44, 45" in text
    assert "seen by several cameras" not in text and out.exists()


@pytest.mark.parametrize("extra, expected", [
    (["--out", "x.yaml"], "--out: expected one per --calib (2), got 1"),
    (["--images", "a"], "--images: expected one per --calib (2), got 1"),
    (["--calib-again"], "--calib: expected each camera's own file"),
])
def test_bad_several_camera_input_is_one_line_and_exit_2(floor, capsys, extra, expected):
    arena, (west, east) = floor
    calibs = ["--calib", str(west), "--calib", str(west if extra == ["--calib-again"] else east)]
    args = [] if extra == ["--calib-again"] else extra
    code = main(["calibrate", "floor", "--synthetic", *calibs, "--arena", str(arena), *args])
    err = capsys.readouterr().err
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1, err


def test_a_camera_that_sees_too_few_markers_is_named(floor, tmp_path, capsys):
    arena, (west, east) = floor
    few = tmp_path / "few.yaml"  # only the first two markers (x = 0.3 m): camera east sees none
    doc = yaml.safe_load(arena.read_text())
    doc["reference_markers"] = doc["reference_markers"][:2]
    few.write_text(yaml.safe_dump(doc), encoding="utf-8")
    code = main(["calibrate", "floor", "--synthetic", "--calib", str(west), "--calib", str(east),
                 "--arena", str(few), "--frames", "2"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"--calib {east}: need at least 2 of the reference markers of {few}" in err
