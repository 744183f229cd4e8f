"""Camera calibration: the YAML file, ray-plane geometry, ChArUco intrinsics, floor pose."""

from __future__ import annotations

import numpy as np
import pytest

from hw_mock.camera import BoardViews, SyntheticCamera
from nxtform.config import ConfigError, load_arena, mock_fleet
from nxtform.vision.calibration import (
    CameraCalibration,
    default_camera,
    intersect_plane,
    look_at,
)
from nxtform.vision.charuco import BoardDetector, calibrate_intrinsics
from nxtform.vision.floor import average_corners, fit_floor_pose
from nxtform.vision.markers import charuco_board

ARENA = load_arena("configs/arena.yaml")


def test_save_load_roundtrip_has_exactly_the_keys(tmp_path) -> None:
    import yaml

    cal = default_camera()
    path = tmp_path / "camera.yaml"
    cal.save(path)
    data = yaml.safe_load(path.read_text())
    assert list(data) == ["image_size", "camera_matrix", "dist_coeffs", "rvec", "tvec",
                          "rms_reprojection_px"]
    back = CameraCalibration.load(path)
    assert back.image_size == cal.image_size
    for a in ("camera_matrix", "dist_coeffs", "rvec", "tvec"):
        assert np.allclose(getattr(back, a), getattr(cal, a))


def test_shipped_default_matches_hw_mock_default() -> None:
    shipped = CameraCalibration.load("calibration/camera.yaml")
    d = default_camera()
    assert shipped.image_size == d.image_size
    assert np.allclose(shipped.camera_matrix, d.camera_matrix)
    assert np.allclose(shipped.rvec, d.rvec) and np.allclose(shipped.tvec, d.tvec)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("tvec"), "tvec: expected this key"),
        (lambda d: d.update(camera_matrix=[[1, 0, 0], [0, 1, 0]]), "camera_matrix: expected a 3x3"),
        (lambda d: d.update(dist_coeffs=[0.1, 0.2]), "dist_coeffs: expected a 5 matrix"),
        (lambda d: d.update(rvec="up"), "rvec: expected a 3 matrix"),
        (lambda d: d.update(extra=1), "extra: unknown key"),
        (lambda d: d.update(image_size=[1280]), "image_size: expected a list of 2"),
    ],
)
def test_bad_calibration_file_names_file_and_key(tmp_path, edit, message) -> None:
    import yaml

    data = default_camera().to_dict()
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        CameraCalibration.load(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_intersect_plane_inverts_projection() -> None:
    cal = default_camera(tilt_deg=12.0)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 4, 50), rng.uniform(0, 3, 50), rng.uniform(0, 0.3, 50)])
    back = intersect_plane(cal, cal.project(pts), pts[:, 2])
    assert np.abs(back - pts).max() < 1e-6


def test_look_at_sees_the_floor_unmirrored() -> None:
    rvec, tvec = look_at(np.array([2.0, 1.5, 3.0]), np.array([2.0, 1.5, 0.0]))
    cal = default_camera()
    cal = cal.with_pose(rvec, tvec)
    o, x, y = cal.project(np.array([[2.0, 1.5, 0], [2.5, 1.5, 0], [2.0, 2.0, 0]]))
    assert x[0] > o[0] + 50 and abs(x[1] - o[1]) < 0.05  # +x world -> right in the image
    assert y[1] < o[1] - 50  # +y world -> up in the image


def test_default_camera_sees_the_whole_arena_at_marker_height() -> None:
    cal = CameraCalibration.load("calibration/camera.yaml")
    w, h = cal.image_size
    for z in (0.0, 0.12):
        xs, ys = np.meshgrid(np.linspace(0, 4, 41), np.linspace(0, 3, 31))
        uv = cal.project(np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)]))
        assert uv[:, 0].min() > 5 and uv[:, 0].max() < w - 6
        assert uv[:, 1].min() > 5 and uv[:, 1].max() < h - 6


@pytest.fixture(scope="module")
def intrinsics():
    truth = default_camera()
    images = BoardViews(truth, charuco_board(), seed=0).covering_views(30)
    det = BoardDetector()
    views = [v for i, img in enumerate(images) if (v := det.find(img, i)) is not None]
    return truth, calibrate_intrinsics(views, truth.image_size)


@pytest.mark.slow
def test_charuco_intrinsics_within_half_a_percent(intrinsics) -> None:
    truth, res = intrinsics
    k, k0 = res.camera_matrix, truth.camera_matrix
    assert res.views >= 25
    assert abs(k[0, 0] / k0[0, 0] - 1) < 0.005
    assert abs(k[1, 1] / k0[1, 1] - 1) < 0.005
    assert abs(k[0, 2] - k0[0, 2]) < 5 and abs(k[1, 2] - k0[1, 2]) < 5
    assert res.rms_px < 0.5
    assert res.coverage > 0.8
    assert "rms reprojection error" in res.report()


@pytest.mark.slow
def test_floor_pose_from_reference_markers_within_2mm(intrinsics) -> None:
    truth, res = intrinsics
    cam = SyntheticCamera(truth, mock_fleet(1), ARENA, seed=4)
    frames = [cam.render(np.array([[2.0, 1.5, 0.0]]), i / 30)[0] for i in range(10)]
    corners = average_corners(frames, {m.marker_id for m in ARENA.reference_markers})
    assert set(corners) == {40, 41, 42, 43, 44, 45}
    intr = CameraCalibration(truth.image_size, res.camera_matrix, res.dist_coeffs,
                             np.zeros(3), np.zeros(3), res.rms_px)
    floor = fit_floor_pose(intr, ARENA, corners)
    est = intr.with_pose(floor.rvec, floor.tvec)
    xs, ys = np.meshgrid(np.linspace(0, 4, 21), np.linspace(0, 3, 16))
    for z in (0.0, 0.12):
        pts = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])
        back = intersect_plane(est, truth.project(pts), z)
        assert np.hypot(*(back[:, :2] - pts[:, :2]).T).max() < 0.002


def test_floor_needs_two_reference_markers() -> None:
    cal = default_camera()
    with pytest.raises(ValueError, match="at least 2"):
        fit_floor_pose(cal, ARENA, {40: np.zeros((4, 2))})
