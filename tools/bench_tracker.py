"""Benchmark: the tracker vs OpenCV's default ArucoDetector on the same rendered frames.

Both use the same pose method (ray-plane at the marker's height). Scene: 1280x720, camera
2.2 m high (f = 1000 px), 10 robots with 5 and 8 cm markers driving 0.15 m circles at
0.3 m/s, 4 ms exposure, 30 fps. Frames are rendered first; then each frame is given to both
detectors in alternation, so that load on the machine hits both alike. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from hw_mock.camera import CircleScene, SyntheticCamera, accuracy_camera, mixed_fleet
from nxtform.config import load_arena
from nxtform.geometry import wrap
from nxtform.vision.aruco import plane_poses
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.markers import dictionary
from nxtform.vision.tracker import Tracker


def default_poses(det: cv2.aruco.ArucoDetector, img: np.ndarray, ids: np.ndarray,
                  calib: CameraCalibration, sizes: np.ndarray, heights: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's default detector, then the same ray-plane pose: (N, 3) poses and seen (N,)."""
    corners, found, _ = det.detectMarkers(img)
    n = len(ids)
    poses = np.full((n, 3), np.nan)
    seen = np.zeros(n, bool)
    if found is None:
        return poses, seen
    index = {int(m): i for i, m in enumerate(ids)}
    rows = [(k, index[int(m)]) for k, m in enumerate(found.ravel()) if int(m) in index]
    if rows:
        c = np.stack([np.asarray(corners[k], float).reshape(4, 2) for k, _ in rows])
        ri = np.array([i for _, i in rows])
        p, _ = plane_poses(calib, c, sizes[ri], heights[ri])
        poses[ri] = p
        seen[ri] = True
    return poses, seen


def main() -> int:
    """Run the benchmark and print the JSON summary as the last line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    fleet = mixed_fleet(10)
    calib = accuracy_camera()
    arena = load_arena(Path(__file__).parents[1] / "configs/arena.yaml")
    cam = SyntheticCamera(calib, fleet, arena, seed=args.seed)
    scene = CircleScene.grid(10, (1.0, 3.0), (1.1, 1.9), seed=args.seed, speed_mps=0.3)
    frames = []
    t0 = time.perf_counter()
    for f in range(args.frames):
        t = f / 30.0
        frames.append((t, *cam.render(scene.poses(t), t, scene.velocities(), exposure_s=0.004)))
    render_ms = (time.perf_counter() - t0) / args.frames * 1e3
    tracker = Tracker(fleet, calib)
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    ids = tracker.ids
    ours_s = theirs_s = 0.0
    pos_err, head_err, d_err = [], [], []
    seen = dseen = visible = 0
    for t, img, truth in frames:
        a = time.perf_counter()
        res = tracker.update(img, t)
        b = time.perf_counter()
        dp, ds = default_poses(default, img, ids, calib, tracker.sizes, tracker.heights)
        c = time.perf_counter()
        ours_s += b - a
        theirs_s += c - b
        vis = truth.visible
        ok = res.seen & vis
        seen += int(ok.sum())
        dseen += int((ds & vis).sum())
        visible += int(vis.sum())
        pos_err += list(np.hypot(*(res.poses[ok, :2] - truth.poses[ok, :2]).T))
        head_err += list(np.abs(wrap(res.poses[ok, 2] - truth.poses[ok, 2])))
        dk = ds & vis
        d_err += list(np.hypot(*(dp[dk, :2] - truth.poses[dk, :2]).T))
    n = len(frames)
    out = {
        "bench": "tracker",
        "ms_per_frame": round(ours_s / n * 1e3, 3),
        "default_ms_per_frame": round(theirs_s / n * 1e3, 3),
        "speedup": round(theirs_s / ours_s, 2),
        "pos_err_p95_mm": round(float(np.percentile(pos_err, 95)) * 1e3, 3),
        "heading_err_p95_deg": round(float(np.degrees(np.percentile(head_err, 95))), 3),
        "detect_rate": round(seen / visible, 4),
        "default_detect_rate": round(dseen / visible, 4),
    }
    print(f"frames {n}, render {render_ms:.2f} ms/frame, default detector + plane "
          f"pos p95 {np.percentile(d_err, 95) * 1e3:.3f} mm")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
