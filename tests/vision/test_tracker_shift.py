"""Following that fails for many robots at once: a few probes are found in their windows and
the others followed again from their predictions moved by a probe's shift, instead of a search
window each (tracker.Tracker._follow_shifted)."""

from __future__ import annotations

import numpy as np

from hw_mock.sweep import CONDITIONS, VIEWS, SweepScene
from nxtform.vision.tracker import Tracker, TrackerParams, TrackResult

FPS = 30.0
STEP = np.array([0.02, 0.0])  # 0.6 m/s: from a prediction with no velocity yet, 2 cm off


def _two_frames(moves: np.ndarray, params: TrackerParams | None = None
                ) -> tuple[TrackResult, np.ndarray]:
    """30 markers (the accuracy camera's 8 cm grid) still in frame 0, moved by `moves` (N, 2)
    in frame 1: frame 1's result and the true poses."""
    scene = SweepScene(VIEWS["accuracy-8cm"], CONDITIONS["nominal"], seed=3)
    tracker = Tracker(scene.fleet, scene.calib, params)
    start = scene.poses(np.array([0.0, 0.0, np.radians(100.0)]))
    img, _ = scene.camera.render(start, 1.0)
    assert tracker.update(img, 0.0).seen.all()
    moved = start.copy()
    moved[:, :2] += moves
    img, truth = scene.camera.render(moved, 1.0)
    res = tracker.update(img, 1 / FPS)
    tracker.close()
    return res, truth.poses


def test_a_team_moving_together_is_followed_from_two_probes() -> None:
    res, truth = _two_frames(np.tile(STEP, (30, 1)))
    assert res.seen.all()
    assert res.window_searched == 2  # the probes
    assert res.shift_followed == 28
    assert np.hypot(*(res.poses[:, :2] - truth[:, :2]).T).max() < 0.001


def test_without_probes_every_robot_has_its_window_and_the_same_poses() -> None:
    shifted, _ = _two_frames(np.tile(STEP, (30, 1)))
    res, truth = _two_frames(np.tile(STEP, (30, 1)), TrackerParams(shift_probes=0))
    assert res.seen.all()
    assert res.window_searched == 30 and res.shift_followed == 0
    assert np.hypot(*(res.poses[:, :2] - truth[:, :2]).T).max() < 0.001
    assert np.hypot(*(res.poses[:, :2] - shifted.poses[:, :2]).T).max() < 0.0005


def test_robots_moving_apart_each_group_by_its_probe_the_rest_in_windows() -> None:
    # The probes are the first and the last robot: ids 1-10 go +x, 21-30 -x, 11-20 +y
    # (no probe's shift: they are searched in their windows).
    moves = np.zeros((30, 2))
    moves[:10] = STEP
    moves[20:] = -STEP
    moves[10:20] = STEP[::-1]
    res, truth = _two_frames(moves)
    assert res.seen.all()
    assert res.shift_followed == 18
    assert res.window_searched == 2 + 10
    assert np.hypot(*(res.poses[:, :2] - truth[:, :2]).T).max() < 0.001
