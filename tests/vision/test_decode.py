"""The second reading of ArUco's squares (decode.py) and how aruco.py uses it."""

from __future__ import annotations

import cv2
import numpy as np

from hw_mock.camera import CircleScene, SyntheticCamera, accuracy_camera
from hw_mock.sweep import CONDITIONS, VIEWS, SweepScene, sweep_path
from nxtform.config import load_arena, mock_fleet
from nxtform.vision.aruco import MarkerDetector, tuned_parameters
from nxtform.vision.decode import read_quads
from nxtform.vision.markers import dictionary

ARENA = load_arena("configs/arena.yaml")


def _frame(seed: int = 5, heading: float | None = None):
    fleet = mock_fleet(8)
    cam = SyntheticCamera(accuracy_camera(), fleet, ARENA, seed=seed)
    scene = CircleScene.grid(8, (1.0, 3.0), (1.2, 1.8), seed=seed, speed_mps=0.0)
    poses = scene.poses(0.0)
    if heading is not None:
        poses[:, 2] = heading
    return cam.render(poses, 0.0)


def test_reads_what_opencv_reads_from_any_corner_order() -> None:
    img, _ = _frame()
    det = cv2.aruco.ArucoDetector(dictionary(), tuned_parameters())
    corners, ids, _ = det.detectMarkers(img)
    ref = np.asarray(corners, float).reshape(-1, 4, 2)
    assert len(ref) >= 8
    for turn in range(4):
        for flip in (False, True):
            quads = np.roll(ref, turn, axis=1)
            if flip:
                quads = quads[:, ::-1]
            got, out = read_quads(img, quads)
            assert (got == ids.ravel()).all()
            assert np.abs(out - ref).max() < 1.0  # ArUco's order, refined corners


def test_a_square_of_clutter_or_a_plain_patch_reads_as_nothing() -> None:
    img = np.full((200, 200), 200, np.uint8)
    cv2.rectangle(img, (60, 60), (120, 120), 30, -1)  # a black square, no pattern
    quads = np.array([[[60, 60], [120, 60], [120, 120], [60, 120]],
                      [[130, 130], [180, 130], [180, 180], [130, 180]]], float)
    ids, _ = read_quads(img, quads)
    assert (ids == -1).all()


def test_a_robots_plate_is_not_read_as_a_marker() -> None:
    # The dark plate with the white-framed marker on it can read as a marker (id 32 looks like
    # that), to ArUco and to the second reading: a square holding a smaller marker is dropped.
    scene = SweepScene(VIEWS["loop-8cm"], CONDITIONS["soft-dark"], seed=3)
    detector = MarkerDetector()
    path = sweep_path()
    misreads = 0
    for offset in path[np.random.default_rng(0).integers(0, len(path), 40)]:
        img, truth = scene.render(offset)
        det = detector.detect(img)
        found, bad, false = scene.score(det.ids, det.corners, truth)
        assert found[truth.visible].all()
        misreads += bad + false
    assert misreads == 0  # 5 without the rule
