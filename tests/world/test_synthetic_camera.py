"""The synthetic overhead camera: geometry of what it draws, ground truth, effects, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from hw_mock.camera import CameraEffects, SyntheticCamera, accuracy_camera, mixed_fleet
from nxtform.config import load_arena
from nxtform.vision.aruco import MarkerDetector
from nxtform.vision.calibration import default_camera

ARENA = load_arena("configs/arena.yaml")
POSES = np.array([[1.2, 1.2, 0.3], [1.8, 1.3, -2.0], [2.5, 1.7, 1.0], [2.9, 1.2, 3.0]])


@pytest.fixture(scope="module")
def cam() -> SyntheticCamera:
    return SyntheticCamera(accuracy_camera(), mixed_fleet(4), ARENA, seed=1)


def test_frame_shape_and_truth(cam: SyntheticCamera) -> None:
    img, truth = cam.render(POSES, 1.5)
    assert img.shape == (720, 1280) and img.dtype == np.uint8
    assert truth.t == 1.5 and truth.names == ["r1", "r2", "r3", "r4"]
    assert np.allclose(truth.poses, POSES) and truth.visible.all()
    assert truth.corners_px.shape == (4, 4, 2)


def test_markers_drawn_where_the_camera_model_puts_them(cam: SyntheticCamera) -> None:
    cam0 = SyntheticCamera(cam.calib, cam.fleet, ARENA,
                           CameraEffects(noise_std=0.0, optics_blur_px=0.0), seed=1)
    img, truth = cam0.render(POSES, 0.0)
    det = MarkerDetector().detect(img)
    for i, mid in enumerate(truth.marker_ids):
        k = np.flatnonzero(det.ids == mid)
        assert len(k) == 1
        # corners in the same order (top-left first): the heading convention holds
        assert np.abs(det.corners[k[0]] - truth.corners_px[i]).max() < 0.6


def test_heading_points_to_printed_top_edge(cam: SyntheticCamera) -> None:
    _, truth = cam.render(np.array([[2.0, 1.5, np.pi / 2]] * 4) + np.c_[np.arange(4) * 0.3,
                                                                        np.zeros((4, 2))], 0.0)
    c = truth.corners_px[0]
    # heading +y (up in the image): the top edge (corners 0, 1) is above the bottom (2, 3)
    assert c[:2, 1].mean() < c[2:, 1].mean() - 10


def test_same_seed_same_frames_other_seed_other_noise() -> None:
    a = SyntheticCamera(default_camera(), mixed_fleet(2), ARENA, seed=5)
    b = SyntheticCamera(default_camera(), mixed_fleet(2), ARENA, seed=5)
    c = SyntheticCamera(default_camera(), mixed_fleet(2), ARENA, seed=6)
    p = POSES[:2]
    ia, ib, ic = a.render(p, 0.1)[0], b.render(p, 0.1)[0], c.render(p, 0.1)[0]
    assert np.array_equal(ia, ib) and not np.array_equal(ia, ic)


def test_motion_blur_grows_with_speed_and_exposure(cam: SyntheticCamera) -> None:
    fx = CameraEffects(noise_std=0.0, flicker=0.0)
    c = SyntheticCamera(cam.calib, cam.fleet, ARENA, fx, seed=1)
    still, _ = c.render(POSES, 0.0)
    slow, _ = c.render(POSES, 0.0, np.tile([0.3, 0.0], (4, 1)), exposure_s=0.004)
    fast, _ = c.render(POSES, 0.0, np.tile([1.5, 0.0], (4, 1)), exposure_s=0.016)
    d_slow = np.abs(slow.astype(int) - still).sum()
    d_fast = np.abs(fast.astype(int) - still).sum()
    assert 0 < d_slow < d_fast


def test_occluded_robot_is_hidden_and_flagged(cam: SyntheticCamera) -> None:
    vis = np.array([True, False, True, True])
    img, truth = cam.render(POSES, 0.0, visible=vis)
    assert truth.visible.tolist() == [True, False, True, True]
    ids = set(MarkerDetector().detect(img).ids.tolist())
    assert 2 not in ids and {1, 3, 4} <= ids


def test_robot_outside_the_image_is_not_visible(cam: SyntheticCamera) -> None:
    p = POSES.copy()
    p[0] = [0.05, 0.05, 0.0]  # far outside the accuracy camera's 2.7 x 1.5 m view
    _, truth = cam.render(p, 0.0)
    assert not truth.visible[0] and truth.visible[1:].all()


def test_brightness_drifts_over_time(cam: SyntheticCamera) -> None:
    a, _ = cam.render(POSES, 0.0)
    b, _ = cam.render(POSES, cam.effects.brightness_period_s / 4)
    assert b.mean() > a.mean() * 1.04


def test_wrong_number_of_poses_is_an_error(cam: SyntheticCamera) -> None:
    with pytest.raises(ValueError, match="expected 4 poses"):
        cam.render(POSES[:3], 0.0)
