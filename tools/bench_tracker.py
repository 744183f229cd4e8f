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
of one frame is wall-clock (perf_counter) and includes what the machine's load adds; the
tracker's CPU time a frame (`cpu_p50_ms`, `cpu_p99_ms`: process time) does not, so on a busy
machine it is the one that shows the tracker's own slow frames.

`--scene loop` is the whole loop's view instead: the dry run's camera (`default_camera()`,
f = 650 px, 2.9 m high, 8 cm markers about 19 px wide), 4 robots on 0.4 m circles at 0.3 m/s,
robot 2 covered for 1 s (frames 100-129, past coasting: lost, then found again) and robot 3
for 5 frames (200-204, coasting).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

import hw_mock.camera as synthetic_camera
from hw_mock.camera import CircleScene, SyntheticCamera, accuracy_camera, mixed_fleet
from hw_mock.sweep import CONDITIONS, VIEWS, SweepScene, sweep_path
from nxtform.config import load_arena, mock_fleet
from nxtform.geometry import wrap
from nxtform.vision.aruco import Detections, default_detector, plane_poses
from nxtform.vision.calibration import CameraCalibration, default_camera
from nxtform.vision.markers import dictionary
from nxtform.vision.tracker import Tracker, TrackerParams, TrackResult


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
    ap.add_argument("--no-net", action="store_true",
                    help="scene: the tracker without its safety net (to measure its cost)")
    ap.add_argument("--sweep", action="store_true",
                    help="the blind-spot sweep instead of a scene (hw_mock/sweep.py)")
    ap.add_argument("--views", default=",".join(VIEWS), help="sweep: views, comma-separated")
    ap.add_argument("--conditions", default=",".join(CONDITIONS),
                    help="sweep: camera conditions, comma-separated")
    ap.add_argument("--step", type=float, default=0.02, help="sweep: offset step, metres")
    ap.add_argument("--headings", type=int, default=None,
                    help="sweep: only the first N of the 15-degree headings")
    ap.add_argument("--quiet-modules", type=int, default=None,
                    help="sweep: draw markers with this wide a quiet zone (modules)")
    ap.add_argument("--blur", type=float, default=None,
                    help="sweep: this lens blur (px) for every condition")
    ap.add_argument("--supersample", type=int, default=2,
                    help="sweep: the renderer's samples per pixel and axis")
    args = ap.parse_args()
    if args.sweep:
        return run_sweep(args)
    return run_scene(args)


def run_scene(args: argparse.Namespace) -> int:
    """The scene benchmark (module docstring)."""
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
    params = TrackerParams(net=not args.no_net) if args.no_net else None
    net, net_s = default_detector(), []
    search = net.detect_windows

    def timed(gray: np.ndarray, windows: list) -> Detections:
        """The net's own search, timed."""
        a = time.perf_counter()
        found = search(gray, windows)
        net_s.append(time.perf_counter() - a)
        return found

    net.detect_windows = timed  # type: ignore[method-assign]
    tracker = Tracker(fleet, calib, params, net_detector=net)
    fired, nets = [], 0
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    ids = tracker.ids
    ours_s = theirs_s = 0.0
    ours, theirs, full, strip, idle = [], [], [], [], []
    pos_err, head_err, d_err = [], [], []
    seen = dseen = visible = 0
    cpu = []  # the tracker's CPU time a frame: what the machine's load does not add
    for t, img, truth in frames:
        a, ca = time.perf_counter(), time.process_time()
        res = tracker.update(img, t)
        b = time.perf_counter()
        cpu.append(time.process_time() - ca)
        tracker.idle_scan_done()  # an idle scan on its worker: done before the default is timed
        b2 = time.perf_counter()  # (that wait is neither's: the scan's CPU is counted below)
        dp, ds = default_poses(default, img, ids, calib, tracker.sizes, tracker.heights)
        c = time.perf_counter()
        ours_s += b - a
        theirs_s += c - b2
        ours.append(b - a)
        theirs.append(c - b2)
        full.append(bool(res.full_frame))
        strip.append(getattr(res, "strip", -1) >= 0 and not getattr(res, "idle_scan", False))
        idle.append(bool(getattr(res, "idle_scan", False)))
        now = getattr(res, "net_rescues", 0) + getattr(res, "net_misses", 0)
        fired.append(now > nets)  # the net searched in this frame
        nets = now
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
    full_a, strip_a, idle_a = np.array(full), np.array(strip), np.array(idle)
    other = ~full_a & ~strip_a & ~idle_a
    out.update({
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3),
        **cpu_percentiles(cpu),
        # the idle scans' worker thread: its CPU a frame, and the tracker's CPU with it
        "idle_worker_cpu_ms_per_frame": round(tracker.idle_scan_cpu_s / n * 1e3, 3),
        "cpu_ms_per_frame": round((sum(cpu) + tracker.idle_scan_cpu_s) / n * 1e3, 3),
        "default_p99_ms": round(float(np.percentile(np.array(theirs) * 1e3, 99)), 3),
        "full_frames": int(full_a.sum()),
        "full_ms": round(float(ms[full_a].mean()), 3) if full_a.any() else None,
        "strip_frames": int(strip_a.sum()),
        "strip_ms": round(float(ms[strip_a].mean()), 3) if strip_a.any() else None,
        "idle_frames": int(idle_a.sum()),
        "idle_ms": round(float(ms[idle_a].mean()), 3) if idle_a.any() else None,
        "net_rescues": int(getattr(res, "net_rescues", 0)),
        "net_misses": int(getattr(res, "net_misses", 0)),
        "window_only_ms": round(float(ms[other].mean()), 3) if other.any() else None,
        "net_frames": int(np.count_nonzero(fired)),
        "net_frames_ms": round(float(ms[np.array(fired)].mean()), 3) if any(fired) else None,
        "net_search_ms": round(float(np.mean(net_s)) * 1e3, 3) if net_s else None,
    })
    print(f"frames {n}, render {render_ms:.2f} ms/frame, default detector + plane "
          f"pos p95 {np.percentile(d_err, 95) * 1e3:.3f} mm")
    print(f"tracker {out['ms_per_frame']:.2f} ms/frame (p50 {out['p50_ms']:.2f}, p99 "
          f"{out['p99_ms']:.2f}, max {out['max_ms']:.2f}; CPU p50 {out['cpu_p50_ms']:.2f}, "
          f"p99 {out['cpu_p99_ms']:.2f}; CPU with the idle scans' worker "
          f"{out['cpu_ms_per_frame']:.2f} a frame) vs default "
          f"{out['default_ms_per_frame']:.2f} (p99 {out['default_p99_ms']:.2f}): "
          f"{out['speedup']:.2f}x; whole-frame searches "
          f"{out['full_frames']} ({out['full_ms']} ms), strip scans {out['strip_frames']} "
          f"({out['strip_ms']} ms), idle scans {out['idle_frames']} ({out['idle_ms']} ms), "
          f"windows only {out['window_only_ms']} ms; net: searched in {out['net_frames']} "
          f"frames ({out['net_frames_ms']} ms, its search {out['net_search_ms']} ms), "
          f"{out['net_rescues']} rescued, "
          f"{out['net_misses']} not found")
    print(json.dumps(out))
    return 0


def cpu_percentiles(cpu_s: list[float]) -> dict[str, float]:
    """The tracker's per-frame CPU time (process time: its OpenCV threads included, the time
    other processes hold the cores excluded), p50 and p99 in ms: on a loaded machine the
    wall-clock p99 is the scheduler's, this one the tracker's own."""
    ms = np.array(cpu_s) * 1e3
    return {"cpu_p50_ms": round(float(np.percentile(ms, 50)), 3),
            "cpu_p99_ms": round(float(np.percentile(ms, 99)), 3)}


def on_grid(path: np.ndarray, step_m: float, heading_step_deg: float = 15.0) -> np.ndarray:
    """Which offsets of a sweep path (K, 3) are the sweep's poses (on the step grid and at a
    heading step), not the turns between them."""
    xy = path[:, :2] / step_m
    deg = np.degrees(path[:, 2]) / heading_step_deg
    return (np.all(np.abs(xy - np.round(xy)) < 1e-6, axis=1)
            & (np.abs(deg - np.round(deg)) < 1e-6))


def sweep_one(scene: SweepScene, path: np.ndarray, poses_at: np.ndarray) -> dict:
    """One view under one condition along the sweep's path: the tracker run over all of its
    frames as a sequence (timed), and at the sweep's poses (`poses_at`), without any prior,
    the tracker's whole-frame detector, its window detector at the predicted windows and
    OpenCV's default detector (timed)."""
    tracker = Tracker(scene.fleet, scene.calib)
    default = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    keys = ["poses", "tracked_poses", "tracker_misses", "tracker_wrong"]
    keys += [f"{who}_{what}" for who in ("detector", "window", "default")
             for what in ("misses", "misreads", "false")]
    out = dict.fromkeys(keys, 0)
    ours, theirs, whole, cpu, kinds = [], [], [], [], []
    res: TrackResult | None = None
    everyone = np.arange(len(tracker.ids))
    dt = np.full(len(everyone), 1 / 30)  # the windows of robots predicted from the last frame
    for f, offset in enumerate(path):
        img, truth = scene.render(offset)
        vis = truth.visible
        a, ca = time.perf_counter(), time.process_time()
        res = tracker.update(img, f / 30.0)
        ours.append(time.perf_counter() - a)
        cpu.append(time.process_time() - ca)
        kinds.append(frame_kind(res))
        tracker.idle_scan_done()  # an idle scan on its worker: done before the default is timed
        out["tracked_poses"] += int(vis.sum())
        out["tracker_misses"] += int(np.count_nonzero(vis & ~res.seen))
        ok = res.seen & vis
        err = np.hypot(*(res.poses[ok, :2] - truth.poses[ok, :2]).T)
        out["tracker_wrong"] += int(np.count_nonzero(err > 0.01))
        if not poses_at[f]:
            continue
        out["poses"] += int(vis.sum())
        b = time.perf_counter()
        corners, ids, _ = default.detectMarkers(img)
        c = time.perf_counter()
        det = tracker.detector.detect(img)
        theirs.append(c - b)
        whole.append(time.perf_counter() - c)
        dd = Detections(np.asarray(ids).ravel() if ids is not None else np.zeros(0, int),
                        np.asarray(corners).reshape(-1, 4, 2))
        wins = [w for _, w in tracker.windows_at(truth.poses, everyone, dt)]
        for name, found in (("detector", det), ("default", dd),
                            ("window", tracker.detector.detect_windows(img, wins))):
            hit, bad, false = scene.score(found.ids, found.corners, truth)
            out[f"{name}_misses"] += int(np.count_nonzero(vis & ~hit))
            out[f"{name}_misreads"] += bad
            out[f"{name}_false"] += false
    out["ours_s"], out["theirs_s"], out["whole_s"], out["cpu_s"] = ours, theirs, whole, cpu
    out["kind_s"] = kinds  # (a list a frame, as the times: summed over scenes alike)
    tracker.close()
    out["idle_worker_s"] = [tracker.idle_scan_cpu_s]  # the idle scans' thread, its CPU
    out["net_rescues"] = res.net_rescues if res is not None else 0
    out["net_misses"] = res.net_misses if res is not None else 0
    return out


FRAME_KINDS = ("whole", "windows", "strip", "idle", "followed")


def frame_kind(res: TrackResult) -> str:
    """What a frame cost beyond following: a whole-frame search, search windows (following
    failed, or a robot was lost), a search strip (a robot lost), an idle scan, or nothing."""
    if res.full_frame:
        return "whole"
    if getattr(res, "window_searched", 0):
        return "windows"
    if res.strip >= 0:
        return "idle" if res.idle_scan else "strip"
    return "followed"


def by_kind(kinds: list[str], ms: np.ndarray, cpu_ms: np.ndarray) -> dict[str, dict]:
    """Per kind of frame: how many, their mean wall and CPU ms, and how many of them are slow
    (over twice the run's p50, wall and CPU): which frames make the p99."""
    k = np.array(kinds)
    slow, cpu_slow = ms > 2 * np.percentile(ms, 50), cpu_ms > 2 * np.percentile(cpu_ms, 50)
    return {name: {"frames": int(np.count_nonzero(k == name)),
                   "ms": round(float(ms[k == name].mean()), 3),
                   "cpu_ms": round(float(cpu_ms[k == name].mean()), 3),
                   "over_2x_p50": int(np.count_nonzero(slow & (k == name))),
                   "cpu_over_2x_p50": int(np.count_nonzero(cpu_slow & (k == name)))}
            for name in FRAME_KINDS if np.any(k == name)}


def _mmf(r: dict, who: str) -> str:
    """'misses (misreads, false)' of one detector."""
    return f"{r[who + '_misses']} ({r[who + '_misreads']}, {r[who + '_false']})"


def run_sweep(args: argparse.Namespace) -> int:
    """The blind-spot sweep: every view under every condition along the whole path."""
    if args.quiet_modules is not None:
        # The synthetic camera draws markers with markers.QUIET_MODULES, bound at its import.
        synthetic_camera.QUIET_MODULES = args.quiet_modules
    path = sweep_path(step_m=args.step, headings=args.headings)
    poses_at = on_grid(path, args.step)
    total: dict = {}
    by = {}
    t0 = time.perf_counter()
    for vname in args.views.split(","):
        for cname in args.conditions.split(","):
            cond = CONDITIONS[cname]
            if args.blur is not None:
                cond = dataclasses.replace(cond, blur_px=args.blur)
            scene = SweepScene(VIEWS[vname], cond, seed=args.seed, supersample=args.supersample)
            r = sweep_one(scene, path, poses_at)
            line = {k: v for k, v in r.items() if not k.endswith("_s")}
            line["ms_per_frame"] = round(float(np.mean(r["ours_s"])) * 1e3, 3)
            line["default_ms_per_frame"] = round(float(np.mean(r["theirs_s"])) * 1e3, 3)
            by[f"{vname}/{cname}"] = line
            print(f"{vname:13s} {cname:12s} poses {r['poses']:6d}  misses (misreads, false): "
                  f"tracker {r['tracker_misses']}, its detector {_mmf(r, 'detector')}, "
                  f"windows {_mmf(r, 'window')}, default {_mmf(r, 'default')}; tracker "
                  f"{line['ms_per_frame']:.2f} ms/frame, default "
                  f"{line['default_ms_per_frame']:.2f}", flush=True)
            for k, v in r.items():
                total[k] = total.get(k, 0) + v if not k.endswith("_s") else total.get(k, []) + v
    ms = np.array(total["ours_s"]) * 1e3
    dms = np.array(total["theirs_s"]) * 1e3
    wms = np.array(total["whole_s"]) * 1e3
    out = {"bench": "tracker-sweep", "frames": len(ms), "poses": total["poses"],
           "step_m": args.step, "headings": args.headings or 24,
           "quiet_modules": args.quiet_modules or synthetic_camera.QUIET_MODULES,
           "supersample": args.supersample, "blur_px": args.blur}
    out.update({k: total[k] for k in total if not k.endswith("_s") and k != "poses"})
    out.update({
        "ms_per_frame": round(float(ms.mean()), 3),
        "default_ms_per_frame": round(float(dms.mean()), 3),
        "speedup": round(float(dms.mean() / ms.mean()), 2),
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3),
        **cpu_percentiles(total["cpu_s"]),
        "cpu_ms_per_frame": round((sum(total["cpu_s"]) + sum(total["idle_worker_s"]))
                                  / len(ms) * 1e3, 3),  # the idle scans' worker included
        "default_p99_ms": round(float(np.percentile(dms, 99)), 3),
        "detector_ms_per_frame": round(float(wms.mean()), 3),
        "frame_kinds": by_kind(total["kind_s"], ms, np.array(total["cpu_s"]) * 1e3),
        "detect_rate": round(1 - total["tracker_misses"] / max(total["tracked_poses"], 1), 6),
        "default_detect_rate": round(1 - total["default_misses"] / max(total["poses"], 1), 6),
        "wall_s": round(time.perf_counter() - t0, 1),
        "by": by,
    })
    print(f"poses {out['poses']} in {out['frames']} frames: misses by the tracker "
          f"{out['tracker_misses']} of {out['tracked_poses']} (wrong by > 1 cm "
          f"{out['tracker_wrong']}); misses (misreads, false detections) by its whole-frame "
          f"detector {_mmf(out, 'detector')}, in its windows {_mmf(out, 'window')}, by "
          f"OpenCV's default {_mmf(out, 'default')}; net rescues {out['net_rescues']}, net "
          f"misses {out['net_misses']}")
    print(f"tracker {out['ms_per_frame']:.2f} ms/frame (p50 {out['p50_ms']:.2f}, p99 "
          f"{out['p99_ms']:.2f}; CPU p50 {out['cpu_p50_ms']:.2f}, p99 {out['cpu_p99_ms']:.2f}) "
          f"vs default {out['default_ms_per_frame']:.2f}: "
          f"{out['speedup']:.2f}x; its whole-frame detector {out['detector_ms_per_frame']:.2f}")
    print("frames by kind (count, mean wall / CPU ms, how many over 2x the p50 wall / CPU): "
          + "; ".join(f"{k} {v['frames']} ({v['ms']:.2f} / {v['cpu_ms']:.2f} ms, "
                      f"{v['over_2x_p50']} / {v['cpu_over_2x_p50']})"
                      for k, v in out["frame_kinds"].items()))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
