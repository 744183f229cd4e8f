"""No blind spot (issue 12): a marker in full view, flat to the camera, tens of pixels across is
found at every pose, on real rendered pixels, by the tracker's own detectors.

The CI-sized sweep: every view of hw_mock/sweep.py (the fleet's 8 cm on the dry run's camera,
8 and 5 cm on the accuracy camera), every 15-degree heading, and at each heading a few of the
2 cm offsets of the grid cell (a different few at each heading, so that all rows and columns of
the cell come up), under the synthetic camera's range of blur and exposure. The full sweep
(every offset) is `python tools/bench_tracker.py --sweep`. OpenCV's default detector's misses on
the same frames are printed beside ours (`pytest -s`); they are not asserted.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from hw_mock.camera import SyntheticCamera
from hw_mock.sweep import ARENA_FILE, CONDITIONS, VIEWS, SweepScene
from nxtform.config import load_arena, mock_fleet
from nxtform.vision.aruco import Detections, MarkerDetector
from nxtform.vision.calibration import default_camera
from nxtform.vision.markers import dictionary
from nxtform.vision.tracker import Tracker

# (view, condition): the dry run's view, the hardest (19 px markers), under all four.
SCENES = [("loop-8cm", c) for c in CONDITIONS] + [
    ("accuracy-8cm", "nominal"), ("accuracy-5cm", "nominal"), ("accuracy-5cm", "soft-dark")]
OFFSETS_PER_HEADING = 3


def _ci_offsets() -> np.ndarray:
    """Offsets (dx, dy, heading): at each of the 24 headings, OFFSETS_PER_HEADING of the
    12 x 12 offsets of the cell (2 cm apart), on diagonals that move on with the heading."""
    return np.array([(0.02 * ((5 * k + 4 * m) % 12), 0.02 * ((7 * m + k) % 12),
                      np.radians(90 + 15 * k))
                     for k in range(24) for m in range(OFFSETS_PER_HEADING)])


def _default(img: np.ndarray, det: cv2.aruco.ArucoDetector) -> Detections:
    """OpenCV's default detector's markers."""
    corners, ids, _ = det.detectMarkers(img)
    if ids is None:
        return Detections.empty()
    return Detections(ids.ravel(), np.asarray(corners).reshape(-1, 4, 2))


@pytest.mark.slow
@pytest.mark.parametrize(("view", "condition"), SCENES)
def test_every_pose_found_and_read_right(view: str, condition: str) -> None:
    scene = SweepScene(VIEWS[view], CONDITIONS[condition], seed=3)
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    poses = misses = misreads = win_misses = win_misreads = d_misses = d_misreads = 0
    everyone = np.arange(len(scene.ids))
    for f, offset in enumerate(_ci_offsets()):
        img, truth = scene.render(offset)
        vis = truth.visible
        tracker = Tracker(scene.fleet, scene.calib)  # no prior: the whole frame is searched
        res = tracker.update(img, f / 30)
        poses += int(vis.sum())
        misses += int(np.count_nonzero(vis & ~res.seen))
        err = np.hypot(*(res.poses[res.seen, :2] - truth.poses[res.seen, :2]).T)
        misreads += int(np.count_nonzero(err > 0.002))
        wins = tracker.windows_at(truth.poses, everyone, np.full(len(everyone), 1 / 30))
        win = tracker.detector.detect_windows(img, [w for _, w in wins])
        found, bad, false = scene.score(win.ids, win.corners, truth)
        win_misses += int(np.count_nonzero(vis & ~found))
        win_misreads += bad + false
        dd = _default(img, default)
        found, bad, false = scene.score(dd.ids, dd.corners, truth)
        d_misses += int(np.count_nonzero(vis & ~found))
        d_misreads += bad + false
    print(f"\n{view} {condition}: {poses} poses; misses: tracker {misses} (wrong {misreads}), "
          f"its windows {win_misses} (misread {win_misreads}); OpenCV default {d_misses} "
          f"(misread {d_misreads})")
    assert poses > 2000
    assert (misses, misreads, win_misses, win_misreads) == (0, 0, 0, 0)


def test_the_issue_scan_of_r4_has_no_miss() -> None:
    """The issue's scan: r4 alone, still, facing +y, x 2.15-2.35 m every 2 cm, y 1.0-2.0 m
    every 0.1 m and at 1.278 m (where `calibrate motors --dry-run` put it and lost it)."""
    fleet = mock_fleet(4)
    r4 = dataclasses.replace(fleet, robots=(fleet.robots[3],))
    cam = SyntheticCamera(default_camera(), r4, load_arena(ARENA_FILE), seed=1)
    detector = MarkerDetector()
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    missed, d_missed = [], []
    ys = [*np.round(np.arange(1.0, 2.001, 0.1), 3), 1.278]
    for x in np.round(np.arange(2.15, 2.3501, 0.02), 3):
        for y in ys:
            img, _ = cam.render(np.array([[x, y, np.pi / 2]]), 0.0)
            if 4 not in detector.detect(img).ids:
                missed.append((x, y))
            if 4 not in _default(img, default).ids:
                d_missed.append((x, y))
    print(f"\nr4 scan: {11 * len(ys)} poses, tracker's detector misses {len(missed)}, "
          f"OpenCV default {len(d_missed)}")
    assert not missed
