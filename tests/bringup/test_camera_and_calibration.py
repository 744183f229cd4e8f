"""The configured camera opened as a flight opens it (a fake V4L2 capture), and the calibration
files' rows."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from nxtform.bringup import calibration_files, camera
from nxtform.config import load_arena, mock_fleet
from nxtform.drive.diffdrive import MotorCalibration
from nxtform.vision.calibration import default_camera
from nxtform.vision.camera import DeviceSettings

REPO = Path(__file__).resolve().parents[2]
ARENA = load_arena(REPO / "configs" / "arena.yaml")


class FakeCapture:
    """A V4L2 device as OpenCV shows it: takes what it supports, gives frames at its rate."""

    def __init__(self, size=(1280, 720), fps=30.0, manual_exposure=True) -> None:
        self.size, self.fps, self.manual = size, fps, manual_exposure
        self.props: dict[int, float] = {cv2.CAP_PROP_AUTO_EXPOSURE: 3.0}
        self._next: float | None = None  # set at the first grab, when the camera starts

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop: int, value: float) -> bool:
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE and not self.manual:
            return False
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return float(self.fps if prop == cv2.CAP_PROP_FPS else self.props.get(prop, 0.0))

    def grab(self) -> bool:
        now = time.monotonic()
        self._next = (now if self._next is None else self._next) + 1.0 / self.fps
        time.sleep(max(0.0, self._next - time.monotonic()))
        return True

    def retrieve(self):
        return True, np.zeros((self.size[1], self.size[0], 3), np.uint8)

    def release(self) -> None:
        pass


LOCKED = DeviceSettings(index=0, width=1280, height=720, fps=30.0, exposure=40.0)


def test_camera_opens_at_size_and_rate_with_exposure_locked():
    row = camera.camera_open_row(LOCKED, "cam.yaml", (1280, 720), lambda i: FakeCapture())
    assert row.ok and row.detail.startswith("1280x720 at ") and "locked at 40" in row.detail


# The exposure checks come after the rate's: asked for a third of the fake camera's rate, a
# loaded machine's slower frames (5.6 fps at load 15 for 30 asked) cannot fail the rate first.
EASY_RATE = DeviceSettings(index=0, width=1280, height=720, fps=10.0, exposure=40.0)


@pytest.mark.parametrize("cap, settings, words", [
    (FakeCapture(size=(640, 480)), LOCKED, "the camera gives 640x480"),
    (FakeCapture(fps=10.0), LOCKED, "asked for 30"),
    (FakeCapture(), DeviceSettings(fps=10.0, exposure=None), "exposure automatic"),
    (FakeCapture(manual_exposure=False), EASY_RATE, "kept automatic exposure"),
])
def test_camera_failures_say_what_to_do(cap, settings, words):
    row = camera.camera_open_row(settings, "cam.yaml", (1280, 720), lambda i: cap)
    assert not row.ok and words in row.detail and row.fix


def test_camera_that_does_not_open():
    class Closed(FakeCapture):
        def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
            return False

    row = camera.camera_open_row(LOCKED, "cam.yaml", None, lambda i: Closed())
    assert not row.ok and "/dev/video0 does not open" in row.detail


def measured_camera(tmp_path: Path) -> Path:
    calib = default_camera(f_px=910.0)  # not the dry run's default: a camera of its own
    calib.rms_reprojection_px = 0.31
    calib.save(tmp_path / "camera.yaml")
    return tmp_path / "camera.yaml"


def test_camera_calibration_made_at_the_cameras_size(tmp_path):
    path = measured_camera(tmp_path)
    row = calibration_files.camera_row(path, calibration_files.load_camera(path), (1280, 720),
                                       "cam.yaml", ARENA)
    assert row.ok and "0.31 px" in row.detail
    row = calibration_files.camera_row(path, calibration_files.load_camera(path), (1920, 1080),
                                       "cam.yaml", ARENA)
    assert not row.ok and "made at 1280x720" in row.detail and "1920x1080" in row.fix


def test_camera_calibration_missing_or_the_default(tmp_path):
    missing = calibration_files.load_camera(tmp_path / "none.yaml")
    assert not missing.ok and "file not found" in missing.detail
    default_camera().save(tmp_path / "d.yaml")
    calib = calibration_files.load_camera(tmp_path / "d.yaml")
    row = calibration_files.camera_row(tmp_path / "d.yaml", calib, (1280, 720), "c", ARENA)
    assert not row.ok and "default camera" in row.detail
    assert calibration_files.camera_row(tmp_path / "d.yaml", calib, (1280, 720), "c", ARENA,
                                        default_ok="the world's").ok


def test_floor_pose_that_does_not_see_the_arena(tmp_path):
    path = measured_camera(tmp_path)
    away = calibration_files.load_camera(path)
    away = away.with_pose(away.rvec, away.tvec + np.array([50.0, 0.0, 0.0]))
    row = calibration_files.camera_row(path, away, (1280, 720), "c", ARENA)
    assert not row.ok and "floor pose" in row.detail


def test_motor_calibration_rows(tmp_path):
    fleet = mock_fleet(2)
    path = tmp_path / "motors.yaml"
    assert "file not found" in calibration_files.motors_row(path, fleet).detail
    MotorCalibration.nominal(1).save(path, ["r1"])
    row = calibration_files.motors_row(path, fleet)
    assert not row.ok and "'r2'" in row.detail
    MotorCalibration.nominal(2).save(path, ["r1", "r2"])
    assert not calibration_files.motors_row(path, fleet).ok  # nominal, not measured
    assert calibration_files.motors_row(path, fleet, nominal_ok="dry run").ok
    MotorCalibration(np.full((2, 2), 10.4), np.full((2, 2), 7.1)).save(path, ["r1", "r2"])
    assert calibration_files.motors_row(path, fleet).ok
