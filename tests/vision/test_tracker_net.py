"""The tracker's safety net: a robot its tuned detector does not find in the predicted window is
searched there again with OpenCV's default parameters, and the rescue (or miss) is counted."""

from __future__ import annotations

import numpy as np

from hw_mock.camera import CircleScene, SyntheticCamera
from nxtform.config import load_arena, mock_fleet
from nxtform.vision.aruco import Detections, MarkerDetector
from nxtform.vision.calibration import default_camera
from nxtform.vision.tracker import Tracker, TrackerParams

ARENA = load_arena("configs/arena.yaml")
FPS = 30.0


class BlindInWindows(MarkerDetector):
    """A tuned detector with a blind spot everywhere in its windows (the whole frame and its
    strips still see): what the net is for."""

    def detect_windows(self, gray: np.ndarray, windows: list) -> Detections:
        return Detections.empty()


def _view(n: int = 4):
    fleet = mock_fleet(n)
    cam = SyntheticCamera(default_camera(), fleet, ARENA, seed=31)
    scene = CircleScene.grid(n, (1.0, 3.0), (0.8, 2.2), seed=31, speed_mps=0.3, radius_m=0.4)
    return cam, scene


def _run(tracker: Tracker, cam: SyntheticCamera, scene: CircleScene, frames: int,
         hide: int | None = None):
    """Track `frames` frames (robot `hide` covered from frame 3 on); the results."""
    out = []
    for f in range(frames):
        t = f / FPS
        vis = np.ones(len(cam.fleet.robots), bool)
        if hide is not None and f >= 3:
            vis[hide] = False
        img, truth = cam.render(scene.poses(t), t, scene.velocities(), visible=vis)
        out.append((tracker.update(img, t), truth))
    return out


def test_the_net_finds_what_the_tuned_windows_miss_and_counts_it() -> None:
    cam, scene = _view()
    # no following: every robot is looked for in its window, every frame
    params = TrackerParams(follow=False)
    tracker = Tracker(cam.fleet, cam.calib, params, detector=BlindInWindows())
    results = _run(tracker, cam, scene, 12)
    for res, truth in results:
        assert res.seen.all()
        err = np.hypot(*(res.poses[:, :2] - truth.poses[:, :2]).T)
        assert err.max() < 0.002
    last = results[-1][0]
    assert last.net_rescues == 4 * 11  # every robot, every frame after the first (whole frame)
    assert last.net_misses == 0


def test_without_the_net_the_blind_windows_lose_robots() -> None:
    cam, scene = _view()
    params = TrackerParams(follow=False, net=False)
    tracker = Tracker(cam.fleet, cam.calib, params, detector=BlindInWindows())
    results = _run(tracker, cam, scene, 12)
    assert not all(res.seen.all() for res, _ in results[1:])  # only strips find them now
    assert results[-1][0].net_rescues == results[-1][0].net_misses == 0


def test_a_covered_robot_is_a_net_miss_while_it_coasts() -> None:
    cam, scene = _view()
    tracker = Tracker(cam.fleet, cam.calib)
    results = _run(tracker, cam, scene, 9, hide=2)
    for f, (res, _) in enumerate(results):
        assert res.seen[[0, 1, 3]].all()
        assert res.seen[2] == (f < 3)
    # covered from frame 3: not followed, not in its window, not found by the net either
    assert results[-1][0].net_misses == 6
    assert results[-1][0].net_rescues == 0
