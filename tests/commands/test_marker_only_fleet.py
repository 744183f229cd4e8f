"""A fleet file of marker keys only (name, marker_id, marker_size_m, marker_height_m) is enough
for the commands that only look (`track`, `markers`); the commands that drive still ask for
the brick with the same one-line message."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nxtform.cli import main

DATA = Path("tests/data")
CAMERA = str(DATA / "clip_camera.yaml")
FLEET = DATA / "clip_fleet.yaml"
MARKER_KEYS = ("name", "marker_id", "marker_size_m", "marker_height_m")


def marker_only(tmp_path: Path) -> Path:
    """clip_fleet.yaml with every key but the marker's taken out."""
    full = yaml.safe_load(FLEET.read_text())
    robots = [{k: r[k] for k in MARKER_KEYS} for r in full["robots"]]
    assert all(len(r) == 4 for r in robots) and len(robots) == len(full["robots"])
    p = tmp_path / "markers_only.yaml"
    p.write_text(yaml.safe_dump({"robots": robots}, sort_keys=False))
    return p


def test_track_on_a_marker_only_fleet_gives_the_same_poses(tmp_path):
    fleet = marker_only(tmp_path)
    video = str(DATA / "clip_ffv1.mkv")
    a, b = tmp_path / "full.csv", tmp_path / "markers.csv"
    assert main(["track", "--video", video, "--camera", CAMERA, "--fleet", str(FLEET),
                 "--out", str(a)]) == 0
    assert main(["track", "--video", video, "--camera", CAMERA, "--fleet", str(fleet),
                 "--out", str(b)]) == 0
    rows = a.read_text().splitlines()
    assert len(rows) > 90  # a header and a pose per robot seen in each of 24 frames
    assert b.read_text() == a.read_text()


def test_markers_on_a_marker_only_fleet(tmp_path):
    out = tmp_path / "markers"
    assert main(["markers", "--fleet", str(marker_only(tmp_path)), "--out", str(out)]) == 0
    assert (out / "robot_r1_id1.png").exists()


@pytest.mark.parametrize("command", [
    ["bricks"],
    ["calibrate", "motors", "--dry-run"],
])
def test_driving_commands_still_ask_for_the_brick(tmp_path, capsys, command):
    fleet = marker_only(tmp_path)
    code = main([*command, "--fleet", str(fleet)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and f"{fleet}: robots[0].brick: expected this key" in err[0], err


def test_a_typo_in_a_marker_only_fleet_is_still_an_error(tmp_path, capsys):
    p = tmp_path / "fleet.yaml"
    p.write_text("robots:\n  - {name: r1, marker_id: 1, marker_size_m: 0.08, "
                 "marker_hieght_m: 0.12}\n")
    code = main(["track", "--video", str(DATA / "clip_ffv1.mkv"), "--camera", CAMERA,
                 "--fleet", str(p), "--out", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "robots[0].marker_height_m: expected this key" in err[0], err
