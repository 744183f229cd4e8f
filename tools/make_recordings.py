"""Make the recorded clips of tests/data from the synthetic camera, with their ground truth.

Writes, for each codec, `<name>.<ext>`, `<name>.<ext>.times.csv` (frame, t_capture) and
`<name>.truth.csv` (frame, t, name, marker_id, x, y, theta, visible), plus the camera and fleet
files the clips were drawn with. 640x360 frames keep the clips small; run from the repo root:
`python tools/make_recordings.py`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

from hw_mock.camera import CameraEffects, CircleScene, SyntheticCamera
from nxtform.config import load_arena, mock_fleet
from nxtform.vision.calibration import CameraCalibration, default_camera

CLIPS = {"clip_ffv1": ("FFV1", ".mkv"), "clip_mjpg": ("MJPG", ".avi")}


def clip_camera() -> CameraCalibration:
    """640x360, f = 560 px, 1.6 m above the middle of the arena, tilted 6 degrees."""
    return default_camera(arena_centre=(2.0, 1.5), height_m=1.6, f_px=560.0, tilt_deg=6.0,
                          image_size=(640, 360))


def fleet_yaml(n: int) -> dict:
    """The mock fleet of n robots as fleet.yaml content."""
    robots = []
    for r in mock_fleet(n).robots:
        robots.append({"name": r.name, "marker_id": r.marker_id, "marker_size_m": r.marker_size_m,
                       "marker_height_m": r.marker_height_m, "brick": f"mock:{r.name}",
                       "left_port": r.left_port, "right_port": r.right_port,
                       "motor_direction": r.motor_direction, "wheel_radius_m": r.wheel_radius_m,
                       "track_m": r.track_m, "radius_m": r.radius_m})
    return {"robots": robots}


def main() -> int:
    """Render the scene once per codec and write the files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="tests/data")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--robots", type=int, default=4)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(__file__).resolve().parents[1]
    calib = clip_camera()
    calib.save(out / "clip_camera.yaml")
    (out / "clip_fleet.yaml").write_text(
        "# The robots of the recorded test clips (tools/make_recordings.py).\n"
        + yaml.safe_dump(fleet_yaml(args.robots), sort_keys=False))
    fleet = mock_fleet(args.robots)
    arena = load_arena(root / "configs/arena.yaml")
    cam = SyntheticCamera(calib, fleet, arena, CameraEffects(noise_std=1.0), seed=5)
    scene = CircleScene.grid(args.robots, (1.6, 2.4), (1.25, 1.75), seed=5, speed_mps=0.3,
                             radius_m=0.12)
    hide = np.ones(args.robots, bool)
    for stem, (codec, ext) in CLIPS.items():
        path = out / f"{stem}{ext}"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 30.0,
                                 calib.image_size, isColor=False)
        times, truth = ["frame,t_capture"], ["frame,t,name,marker_id,x,y,theta,visible"]
        t0 = 100.0  # capture times on a monotonic clock need not start at 0
        for f in range(args.frames):
            t = t0 + f / 30.0
            vis = hide.copy()
            if 12 <= f < 15:
                vis[1] = False  # robot r2 hidden for 0.1 s: the tracker must coast
            img, tr = cam.render(scene.poses(t - t0), t, scene.velocities(), visible=vis)
            writer.write(img)
            times.append(f"{f},{t:.6f}")
            for i, name in enumerate(tr.names):
                x, y, th = tr.poses[i]
                truth.append(f"{f},{t:.6f},{name},{tr.marker_ids[i]},{x:.6f},{y:.6f},{th:.6f},"
                             f"{int(tr.visible[i])}")
        writer.release()
        path.with_name(path.name + ".times.csv").write_text("\n".join(times) + "\n")
        (out / f"{stem}.truth.csv").write_text("\n".join(truth) + "\n")
        print(f"{path}: {path.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
