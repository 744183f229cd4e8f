"""Benchmark: the tracker vs OpenCV's default ArucoDetector on the same rendered frames.

Both use the same pose method (ray-plane at the marker's height). Scene: 1280x720, camera
2.2 m high (f = 1000 px), 10 robots with 5 and 8 cm markers driving 0.15 m circles at
0.3 m/s, 4 ms exposure, 30 fps. Frames are rendered first; then each frame is given to both
detectors in alternation, so that load on the machine hits both alike. Last line: JSON.

Besides the mean per-frame cost of both (and their ratio, "speedup"), the JSON holds the
tracker's per-frame p50 / p99 / max (the real-time loop cares about the slow frames), the
default detector's p99, and the mean cost and count of the tracker's frames with a search
beyond its robots' windows: a whole-frame search (`full_*`: the first frame, or no robot
tracked) and a strip scan (`strip_*`: one strip of the frame, see docs/vision.md). The time
of one frame is wall-clock (perf_counter) and includes what the machine's load adds.

`--scene loop` is the whole loop's view instead: the dry run's camera (`default_camera()`,
f = 650 px, 2.9 m high, 8 cm markers about 19 px wide), 4 robots on 0.4 m circles at 0.3 m/s,
robot 2 covered for 1 s (frames 100-129, past coasting: lost, then found again) and robot 3
for 5 frames (200-204, coasting).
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
from nxtform.config import load_arena, mock_fleet
from nxtform.geometry import wrap
from nxtform.vision.aruco import plane_poses
from nxtform.vision.calibration import CameraCalibration, default_camera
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
    ap.add_argument("--scene", choices=("accuracy", "loop"), default="accuracy")
    args = ap.parse_args()
    arena = load_arena(Path(__file__).parents[1] / "configs/arena.yaml")
    if args.scene == "loop":
        fleet = mock_fleet(4)
        calib = default_camera()
        scene = CircleScene.grid(4, (1.0, 3.0), (0.8, 2.2), seed=args.seed, speed_mps=0.3,
                                 radius_m=0.4)
    else:
        fleet = mixed_fleet(10)
        calib = accuracy_camera()
        scene = CircleScene.grid(10, (1.0, 3.0), (1.1, 1.9), seed=args.seed, speed_mps=0.3)
    cam = SyntheticCamera(calib, fleet, arena, seed=args.seed)
    frames = []
    t0 = time.perf_counter()
    for f in range(args.frames):
        t = f / 30.0
        vis = np.ones(len(fleet.robots), bool)
        if args.scene == "loop":
            vis[1] = not 100 <= f < 130
            vis[2] = not 200 <= f < 205
        frames.append((t, *cam.render(scene.poses(t), t, scene.velocities(), exposure_s=0.004,
                                      visible=vis)))
    render_ms = (time.perf_counter() - t0) / args.frames * 1e3
    tracker = Tracker(fleet, calib)
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    ids = tracker.ids
    ours_s = theirs_s = 0.0
    ours, theirs, full, strip = [], [], [], []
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
        ours.append(b - a)
        theirs.append(c - b)
        full.append(bool(res.full_frame))
        strip.append(getattr(res, "strip", -1) >= 0)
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
        "bench": "tracker" if args.scene == "accuracy" else "tracker-loop",
        "ms_per_frame": round(ours_s / n * 1e3, 3),
        "default_ms_per_frame": round(theirs_s / n * 1e3, 3),
        "speedup": round(theirs_s / ours_s, 2),
        "pos_err_p95_mm": round(float(np.percentile(pos_err, 95)) * 1e3, 3),
        "heading_err_p95_deg": round(float(np.degrees(np.percentile(head_err, 95))), 3),
        "detect_rate": round(seen / visible, 4),
        "default_detect_rate": round(dseen / visible, 4),
    }
    ms = np.array(ours) * 1e3
    full_a, strip_a = np.array(full), np.array(strip)
    other = ~full_a & ~strip_a
    out.update({
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3),
        "default_p99_ms": round(float(np.percentile(np.array(theirs) * 1e3, 99)), 3),
        "full_frames": int(full_a.sum()),
        "full_ms": round(float(ms[full_a].mean()), 3) if full_a.any() else None,
        "strip_frames": int(strip_a.sum()),
        "strip_ms": round(float(ms[strip_a].mean()), 3) if strip_a.any() else None,
        "window_only_ms": round(float(ms[other].mean()), 3) if other.any() else None,
    })
    print(f"frames {n}, render {render_ms:.2f} ms/frame, default detector + plane "
          f"pos p95 {np.percentile(d_err, 95) * 1e3:.3f} mm")
    print(f"tracker {out['ms_per_frame']:.2f} ms/frame (p50 {out['p50_ms']:.2f}, p99 "
          f"{out['p99_ms']:.2f}, max {out['max_ms']:.2f}) vs default "
          f"{out['default_ms_per_frame']:.2f} (p99 {out['default_p99_ms']:.2f}): "
          f"{out['speedup']:.2f}x; whole-frame searches "
          f"{out['full_frames']} ({out['full_ms']} ms), strip scans {out['strip_frames']} "
          f"({out['strip_ms']} ms), windows only {out['window_only_ms']} ms")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
