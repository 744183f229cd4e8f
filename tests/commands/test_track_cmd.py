"""`nxtform track` on the recorded clips of tests/data, and the commands' bad-input errors."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from nxtform.cli import main
from nxtform.geometry import wrap

DATA = Path("tests/data")
CAMERA = str(DATA / "clip_camera.yaml")
FLEET = str(DATA / "clip_fleet.yaml")


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _compare(poses_csv: Path, truth_csv: Path) -> tuple[np.ndarray, np.ndarray, float, set]:
    est = {(int(r["frame"]), r["name"]): r for r in _read(poses_csv)}
    pos, head, hidden_seen = [], [], set()
    visible = found = 0
    for r in _read(truth_csv):
        key = (int(r["frame"]), r["name"])
        if r["visible"] == "0":
            if key in est:
                hidden_seen.add(key)
            continue
        visible += 1
        if key not in est:
            continue
        found += 1
        e = est[key]
        pos.append(np.hypot(float(e["x"]) - float(r["x"]), float(e["y"]) - float(r["y"])))
        head.append(abs(wrap(float(e["theta"]) - float(r["theta"]))))
    return np.array(pos), np.array(head), found / visible, hidden_seen


@pytest.mark.parametrize(("clip", "pos_mm"), [("clip_ffv1.mkv", 1.0), ("clip_mjpg.avi", 2.0)])
def test_track_recorded_clip_matches_ground_truth(tmp_path, clip, pos_mm) -> None:
    out = tmp_path / "poses.csv"
    rc = main(["track", "--video", str(DATA / clip), "--camera", CAMERA, "--fleet", FLEET,
               "--out", str(out)])
    assert rc == 0
    header = out.read_text().splitlines()[0]
    assert header == "frame,t,name,marker_id,x,y,theta"
    pos, head, rate, hidden_seen = _compare(out, DATA / (clip.split(".")[0] + ".truth.csv"))
    assert rate > 0.95
    assert not hidden_seen  # the hidden robot is never reported as seen
    assert np.percentile(pos, 95) < pos_mm / 1000
    assert np.degrees(np.percentile(head, 95)) < 1.0
    # capture times come from the .times.csv beside the clip
    assert abs(float(_read(out)[0]["t"]) - 100.0) < 1e-6


def test_track_image_folder(tmp_path) -> None:
    cap = cv2.VideoCapture(str(DATA / "clip_ffv1.mkv"))
    folder = tmp_path / "frames"
    folder.mkdir()
    k = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        cv2.imwrite(str(folder / f"{k:05d}.png"), img)
        k += 1
    cap.release()
    out = tmp_path / "poses.csv"
    assert main(["track", "--video", str(folder), "--camera", CAMERA, "--fleet", FLEET,
                 "--out", str(out)]) == 0
    pos, _, rate, _ = _compare(out, DATA / "clip_ffv1.truth.csv")
    assert rate > 0.95 and np.percentile(pos, 95) < 0.001


def _bad(argv: list[str], capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


def test_unreadable_video_is_one_clear_error(tmp_path, capsys) -> None:
    junk = tmp_path / "junk.mkv"
    junk.write_text("not a video")
    msg = _bad(["track", "--video", str(junk), "--camera", CAMERA, "--fleet", FLEET,
                "--out", str(tmp_path / "p.csv")], capsys)
    assert "cannot read video" in msg and str(junk) in msg
    msg = _bad(["track", "--video", str(tmp_path / "missing.mkv"), "--camera", CAMERA,
                "--fleet", FLEET, "--out", str(tmp_path / "p.csv")], capsys)
    assert "no such video file or image folder" in msg


def test_calibration_with_missing_key_or_bad_shape(tmp_path, capsys) -> None:
    data = yaml.safe_load(Path(CAMERA).read_text())
    del data["dist_coeffs"]
    bad = tmp_path / "cam.yaml"
    bad.write_text(yaml.safe_dump(data))
    msg = _bad(["track", "--video", str(DATA / "clip_ffv1.mkv"), "--camera", str(bad),
                "--fleet", FLEET, "--out", str(tmp_path / "p.csv")], capsys)
    assert str(bad) in msg and "dist_coeffs" in msg
    data = yaml.safe_load(Path(CAMERA).read_text())
    data["camera_matrix"] = [[500, 0, 320], [0, 500, 180]]
    bad.write_text(yaml.safe_dump(data))
    msg = _bad(["track", "--video", str(DATA / "clip_ffv1.mkv"), "--camera", str(bad),
                "--fleet", FLEET, "--out", str(tmp_path / "p.csv")], capsys)
    assert "camera_matrix" in msg and "3x3" in msg


def test_fleet_with_two_robots_on_one_marker(tmp_path, capsys) -> None:
    data = yaml.safe_load(Path(FLEET).read_text())
    data["robots"][1]["marker_id"] = data["robots"][0]["marker_id"]
    bad = tmp_path / "fleet.yaml"
    bad.write_text(yaml.safe_dump(data))
    msg = _bad(["track", "--video", str(DATA / "clip_ffv1.mkv"), "--camera", CAMERA,
                "--fleet", str(bad), "--out", str(tmp_path / "p.csv")], capsys)
    assert "marker_id" in msg and "already used" in msg


def test_frame_size_must_match_calibration(tmp_path, capsys) -> None:
    msg = _bad(["track", "--video", str(DATA / "clip_ffv1.mkv"),
                "--camera", "calibration/camera.yaml", "--fleet", FLEET,
                "--out", str(tmp_path / "p.csv")], capsys)
    assert "640x360" in msg and "1280x720" in msg


def test_record_synthetic_then_track(tmp_path) -> None:
    clip = tmp_path / "rec.mkv"
    assert main(["record", "--synthetic", "--frames", "4", "--seconds", "5",
                 "--out", str(clip)]) == 0
    times = (tmp_path / "rec.mkv.times.csv").read_text().splitlines()
    assert times[0] == "frame,t_capture" and len(times) == 5
    t = [float(x.split(",")[1]) for x in times[1:]]
    assert np.all(np.diff(t) > 0)
    out = tmp_path / "p.csv"
    assert main(["track", "--video", str(clip), "--out", str(out)]) == 0
    rows = _read(out)
    assert {r["name"] for r in rows} == {"r1", "r2", "r3", "r4", "r5", "r6"}


def test_record_without_a_camera_is_one_clear_error(tmp_path, capsys) -> None:
    msg = _bad(["record", "--camera-index", "97", "--out", str(tmp_path / "x.mkv")], capsys)
    assert "no camera at index 97" in msg


@pytest.mark.slow
def test_markers_written_at_true_size(tmp_path) -> None:
    from nxtform.vision.markers import dictionary

    assert main(["markers", "--out", str(tmp_path), "--dpi", "200"]) == 0
    listing = (tmp_path / "markers.txt").read_text()
    assert "top edge = robot front" in listing and "id 40" in listing
    img = cv2.imread(str(tmp_path / "robot_r1_id1.png"), cv2.IMREAD_GRAYSCALE)
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary()).detectMarkers(img)
    assert ids is not None and ids.ravel().tolist() == [1]
    c = corners[0].reshape(4, 2)
    side_m = np.linalg.norm(c[1] - c[0]) / 200 * 0.0254
    assert side_m == pytest.approx(0.08, rel=0.01)
    assert c[0, 1] < c[3, 1] and c[1, 1] < c[2, 1]  # printed top edge is at the top
    pdf = (tmp_path / "robot_r1_id1.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    for stem in ("reference_id45", "charuco_board"):
        assert (tmp_path / f"{stem}.pdf").exists() and (tmp_path / f"{stem}.png").exists()


def test_calibrate_floor_and_intrinsics_synthetic(tmp_path) -> None:
    from nxtform.vision.calibration import CameraCalibration, default_camera

    out = tmp_path / "camera.yaml"
    shutil.copy("calibration/camera.yaml", out)
    assert main(["calibrate", "floor", "--synthetic", "--calib", str(out), "--frames", "3"]) == 0
    cal = CameraCalibration.load(out)
    assert np.allclose(cal.centre, default_camera().centre, atol=0.01)
    assert main(["calibrate", "intrinsics", "--synthetic", "--out", str(out),
                 "--max-views", "12"]) == 0
    cal2 = CameraCalibration.load(out)
    assert np.allclose(cal2.rvec, cal.rvec)  # the pose is kept
    assert cal2.camera_matrix[0, 0] == pytest.approx(650.0, rel=0.02)
