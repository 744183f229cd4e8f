"""Calibration rows: the camera's file (intrinsics and floor pose, `nxtform calibrate
intrinsics` and `floor`) made at the camera's image size, and motors.yaml with an entry for
every robot of the fleet (`nxtform calibrate motors`). docs/calibration.md makes them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nxtform.bringup.rows import Row, ok, todo
from nxtform.config import ArenaConfig, ConfigError, FleetConfig
from nxtform.drive.diffdrive import MotorCalibration
from nxtform.nominal import NOMINAL_MOTOR
from nxtform.vision.calibration import CameraCalibration, default_camera

CAMERA_CHECK = "camera calibration"
MOTORS_CHECK = "motor calibration"
CALIBRATE_CAMERA = (
    "nxtform calibrate intrinsics, then nxtform calibrate floor (docs/calibration.md)")


def load_camera(path: Path) -> CameraCalibration | Row:
    """The calibration, or the row saying why it cannot be used."""
    if not path.exists():
        return todo(CAMERA_CHECK, f"{path}: file not found", CALIBRATE_CAMERA)
    try:
        return CameraCalibration.load(path)
    except ConfigError as exc:
        return todo(CAMERA_CHECK, str(exc), f"fix the file, or make it again: {CALIBRATE_CAMERA}")


def _is_default(calib: CameraCalibration) -> bool:
    d = default_camera()
    return (calib.image_size == d.image_size and np.allclose(calib.camera_matrix, d.camera_matrix)
            and np.allclose(calib.dist_coeffs, d.dist_coeffs))


def _arena_in_view(calib: CameraCalibration, arena: ArenaConfig) -> bool:
    """The camera is above the floor and sees the arena's centre (the floor pose is sane)."""
    cx, cy = arena.centre
    cam = calib.rotation @ np.array([cx, cy, 0.0]) + calib.tvec
    if calib.centre[2] <= 0 or cam[2] <= 0:
        return False
    u, v = calib.project(np.array([[cx, cy, 0.0]]))[0]
    w, h = calib.image_size
    return bool(0 <= u < w and 0 <= v < h)


def camera_row(path: Path, calib: CameraCalibration | Row, size: tuple[int, int],
               size_from: str, arena: ArenaConfig, default_ok: str | None = None) -> Row:
    """Made at `size` (the camera's, as `size_from` says), a floor pose that sees the arena,
    and (on hardware: `default_ok` None) not the dry run's default camera."""
    if isinstance(calib, Row):
        return calib
    w, h = calib.image_size
    if (w, h) != tuple(size):
        return todo(CAMERA_CHECK, f"{path} was made at {w}x{h}, {size_from} is "
                    f"{size[0]}x{size[1]}", f"calibrate at {size[0]}x{size[1]}: "
                    f"{CALIBRATE_CAMERA}, or set width/height back to {w}x{h}")
    if not _arena_in_view(calib, arena):
        return todo(CAMERA_CHECK, f"{path}: its floor pose does not see the arena's centre "
                    f"{arena.centre}", "nxtform calibrate floor (the reference markers in view)")
    if _is_default(calib):
        if default_ok is None:
            return todo(CAMERA_CHECK, f"{path} is the dry run's default camera, not this one",
                        CALIBRATE_CAMERA)
        return ok(CAMERA_CHECK, f"{path}: {w}x{h}, {default_ok}")
    return ok(CAMERA_CHECK, f"{path}: {w}x{h} as {size_from}, reprojection "
              f"{calib.rms_reprojection_px:.2f} px, floor pose sees the arena")


def motors_row(path: Path, fleet: FleetConfig, nominal_ok: str | None = None) -> Row:
    """An entry for every robot; on hardware (`nominal_ok` None) measured, not the nominal
    motor every entry of the shipped file has."""
    names = fleet.names()
    run = "nxtform calibrate motors (docs/calibration.md)"
    if not path.exists():
        return todo(MOTORS_CHECK, f"{path}: file not found (fly would use the nominal motor)", run)
    try:
        cal = MotorCalibration.load(path, names)
    except ConfigError as exc:
        return todo(MOTORS_CHECK, str(exc), run)
    nominal = (np.allclose(cal.gain_dps_per_power, NOMINAL_MOTOR.gain_dps_per_power)
               and np.allclose(cal.deadband_power, NOMINAL_MOTOR.deadband_power))
    if nominal:
        if nominal_ok is None:
            return todo(MOTORS_CHECK, f"{path}: every entry is the nominal motor, not measured",
                        run)
        return ok(MOTORS_CHECK, f"{path}: {len(names)} robots, nominal values ({nominal_ok})")
    return ok(MOTORS_CHECK, f"{path}: measured entries for {', '.join(names)}")
