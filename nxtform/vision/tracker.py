"""Robot poses from camera frames: detect markers (in windows around predictions, again with
OpenCV's default parameters where that found nothing, one strip of the frame per tick for the
robots not found there, the whole frame only when no robot is tracked), place them on their
planes, filter, reject jumps, coast.
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from nxtform.config import MarkerFleet
from nxtform.geometry import Array, wrap
from nxtform.vision.aruco import (
    Detections,
    MarkerDetector,
    default_detector,
    plane_poses,
    to_gray,
)
from nxtform.vision.calibration import CameraCalibration, intersect_plane
from nxtform.vision.filter import ConstantVelocityFilter
from nxtform.vision.refine import refine_poses
from nxtform.vision.verify import follow

# The longest a frame waits for the last frame's idle scan (wall time): it takes about a ms.
IDLE_SCAN_WAIT_S = 5.0


@dataclass(frozen=True)
class TrackerParams:
    """Tuning of the tracker; the defaults suit robots of up to 1 m/s seen at 30 fps."""

    coast_s: float = 0.5  # keep predicting a lost robot this long
    full_frame_every: int = 60  # with every robot seen, the frame is still scanned once this often
    scan_strips: int = 6  # a robot is missing: one of this many overlapping strips a frame
    idle_strips: int = 12  # none is: one of this many thinner ones (quick) now and then
    window_sides: float = 2.4  # search window width in marker sides
    window_margin_m: float = 0.01  # plus this, plus a quarter of max speed x time since seen
    max_speed_mps: float = 1.0  # widens windows and the jump gate with time since last seen
    jump_m: float = 0.06  # a measurement this far from the prediction (plus speed) is a jump
    accept_after: int = 3  # consistent "jumps" in a row mean the robot really moved
    size_tolerance: float = 0.15  # fitted side vs configured side, relative
    refine: bool = True  # edge-based sub-pixel fit on the plane (else ArUco corners only)
    follow: bool = True  # measure robots seen last frame from their prediction (verify.py)
    net: bool = True  # search a window that found nothing again with OpenCV's defaults
    # Following failed for this many robots at once (or more): a few of them (`shift_probes`)
    # are found in their windows first and the others followed again from their predictions
    # moved as the probes' were (a team turning together, a tracker's second frame).
    shift_min: int = 4
    shift_probes: int = 2
    # An idle scan (every robot measured: it can only count unknown ids) searches a copy of
    # its strip on a worker thread, its count taken at the next frame: never a slow frame.
    idle_on_thread: bool = True


@dataclass
class TrackResult:
    """Poses in fleet order at time `t`, with what was seen and counters since the start."""

    t: float
    poses: Array  # (N, 3) x, y, theta
    velocities: Array  # (N, 3) vx, vy, omega
    seen: Array  # (N,) bool: measured in this frame
    valid: Array  # (N,) bool: seen or coasting
    age_s: Array  # (N,) time since last seen (inf if never)
    unknown_ids: int = 0  # detections of ids not in the fleet (cumulative)
    rejected_jumps: int = 0  # measurements refused as jumps (cumulative)
    rejected_size: int = 0  # detections refused for a wrong apparent size (cumulative)
    full_frame: bool = False  # this frame was searched whole
    unknown_by_id: dict[int, int] = field(default_factory=dict)
    strip: int = -1  # the strip of the frame scanned in this frame (-1: none)
    idle_scan: bool = False  # that strip was one of the thin ones of an idle scan
    # The safety net (cumulative): robots not found in their windows that OpenCV's default
    # parameters found there (a blind spot of the tuned ones), and that they did not either.
    net_rescues: int = 0
    net_misses: int = 0
    # This frame: robots followed again from a probe's shift, and robots looked for in their
    # search windows (probes included): the expensive part of a frame where following failed.
    shift_followed: int = 0
    window_searched: int = 0


class Tracker:
    """Tracks the fleet's markers in frames; call `update` per frame, `predict` any time."""

    def __init__(self, fleet: MarkerFleet, calib: CameraCalibration,
                 params: TrackerParams | None = None,
                 detector: MarkerDetector | None = None,
                 net_detector: MarkerDetector | None = None) -> None:
        self.fleet = fleet
        self.calib = calib
        self.params = params or TrackerParams()
        self.detector = detector or MarkerDetector(subpix_windows=not self.params.refine)
        self.net_detector = net_detector or default_detector()
        self.ids = np.array([r.marker_id for r in fleet.robots])
        self.sizes = np.array([r.marker_size_m for r in fleet.robots])
        self.heights = np.array([r.marker_height_m for r in fleet.robots])
        # Each marker's mounting angle on its robot: poses inside are the markers', reported
        # ones the robots' (heading = the marker's less its mounting angle).
        self.mount_yaw = np.radians([r.marker_yaw_deg for r in fleet.robots])
        self._index = {int(m): i for i, m in enumerate(self.ids)}
        n = len(self.ids)
        self.filter = ConstantVelocityFilter(n)
        self.last_seen = np.full(n, -np.inf)
        self._pending = [0] * n  # consecutive rejected jumps
        self._pending_pose: list[Array | None] = [None] * n
        self._frames = 0
        self._since_scan = 10**9
        self._strip = 0
        self._strips = strips(calib, self.sizes, self.heights, self.params.scan_strips)
        self._idle = 0
        self._idle_strips = strips(calib, self.sizes, self.heights, self.params.idle_strips)
        self._seen_last = np.zeros(n, bool)
        self.unknown_ids = 0
        self.unknown_by_id: dict[int, int] = {}
        self.rejected_jumps = 0
        self.rejected_size = 0
        self.net_rescues = 0
        self.net_misses = 0
        self._frame_counts = [0, 0]  # this frame's shift_followed, window_searched
        self._idle_worker: ThreadPoolExecutor | None = None
        self._idle_scan: Future[Detections] | None = None  # the last idle scan, under way
        self.idle_scan_cpu_s = 0.0  # the worker's CPU time on idle scans (not in `update`'s)

    # ------------------------------------------------------------------ public
    def predict(self, t: float) -> TrackResult:
        """Poses extrapolated to time t with the filter's velocities (nothing is measured)."""
        return self._result(t, np.zeros(len(self.ids), bool), False)

    def update(self, image: Array, t_capture: float) -> TrackResult:
        """Measure the robots in `image` (grey or BGR) captured at `t_capture`."""
        gray = to_gray(image)
        h, w = gray.shape[:2]
        if (w, h) != self.calib.image_size:
            cw, ch = self.calib.image_size
            raise ValueError(f"frame is {w}x{h} but the camera calibration is for {cw}x{ch}")
        p = self.params
        self._count_idle_scan()
        self._frame_counts = [0, 0]
        valid = self._valid(t_capture)
        self._frames += 1
        self._since_scan += 1
        if not bool(np.any(valid)):
            # Nothing to follow (start-up, or every robot lost): the whole frame at once.
            seen = self._ingest(gray, self.detector.detect(gray), t_capture)
            self._since_scan = 0
            self._seen_last = seen
            return self._result(t_capture, seen, True)
        seen = np.zeros(len(self.ids), bool)
        search = valid.copy()
        if p.follow and p.refine:
            tried = valid & self._seen_last
            seen = self._follow(gray, t_capture, tried)
            seen |= self._follow_shifted(gray, t_capture, tried & ~seen)
            search &= ~seen
        wins = self._windows(t_capture, search)
        self._frame_counts[1] += len(wins)
        if wins:
            det = self.detector.detect_windows(gray, [w for _, w in wins])
            seen |= self._ingest(gray, det, t_capture, exclude=seen)
            if p.net:
                seen |= self._net(gray, t_capture, wins, seen)
        strip, idle = self._scan(gray, t_capture, seen)
        self._seen_last = seen
        return self._result(t_capture, seen, False, strip, idle)

    def idle_scan_done(self, timeout_s: float = IDLE_SCAN_WAIT_S) -> None:
        """Wait (bounded) until the idle scan under way, if any, is done; its count is taken
        at the next frame all the same (a benchmark's way to keep it off what it times next)."""
        if self._idle_scan is not None:
            self._idle_scan.exception(timeout=timeout_s)

    def close(self) -> None:
        """Take the last idle scan's count and end the worker thread (if one was started)."""
        self._count_idle_scan()
        if self._idle_worker is not None:
            self._idle_worker.shutdown(wait=True)
            self._idle_worker = None

    # ------------------------------------------------------------------ internals
    def _count_idle_scan(self) -> None:
        """The unknown ids the last frame's idle scan found (it is done by now: it took about a
        ms, and a frame's period has passed); taken at the start of the next frame, so a run's
        counts are the same however the threads were scheduled."""
        pending, self._idle_scan = self._idle_scan, None
        if pending is not None:
            self._count_unknown(pending.result(timeout=IDLE_SCAN_WAIT_S))

    def _count_unknown(self, det: Detections) -> None:
        for mid in det.ids:
            if int(mid) not in self._index:
                self.unknown_ids += 1
                self.unknown_by_id[int(mid)] = self.unknown_by_id.get(int(mid), 0) + 1

    def _start_idle_scan(self, gray: Array, x0: int, x1: int) -> None:
        """An idle scan of columns x0..x1 on the worker, on a copy of them (the frame is the
        caller's once `update` returns)."""
        if self._idle_worker is None:
            self._idle_worker = ThreadPoolExecutor(1, thread_name_prefix="idle-scan")
        x0, x1 = max(int(x0), 0), min(int(x1), gray.shape[1])
        cols = np.array(gray[:, x0:x1])
        self._idle_scan = self._idle_worker.submit(self._idle_scan_job, cols, x0, gray.shape[1])

    def _idle_scan_job(self, cols: Array, x0: int, frame_w: int) -> Detections:
        c0 = time.thread_time()
        try:
            return self.detector.detect_columns(cols, x0, frame_w, quick=True)
        finally:
            self.idle_scan_cpu_s += time.thread_time() - c0

    def _scan(self, gray: Array, t: float, seen: Array) -> tuple[int, bool]:
        """One strip of the frame, searched for robots not measured (`seen` is updated):
        (its index or -1, whether it was an idle scan).

        Every tick while a robot is not measured one of `scan_strips` strips (a lost robot is
        found again within that many frames). With every robot measured, a scan can only
        count unknown ids: one of `idle_strips` thinner strips, quick (one threshold pass),
        often enough to cover the frame every `full_frame_every` frames. A whole-frame search
        would cost one slow tick.
        """
        idle = bool(np.all(seen))
        if idle:
            period = max(1, -(-self.params.full_frame_every // len(self._idle_strips)))
            if self._since_scan < period:
                return -1, False
            k, self._idle = self._idle, (self._idle + 1) % len(self._idle_strips)
            x0, x1 = self._idle_strips[k]
        else:
            k, self._strip = self._strip, (self._strip + 1) % len(self._strips)
            x0, x1 = self._strips[k]
        self._since_scan = 0
        if idle and self.params.idle_on_thread:
            self._start_idle_scan(gray, x0, x1)
            return k, idle
        det = self.detector.detect_strip(gray, x0, x1, quick=idle)
        seen |= self._ingest(gray, det, t, exclude=seen)
        return k, idle

    def _valid(self, t: float) -> Array:
        """Robots seen within the coasting time before t."""
        return (t - self.last_seen) <= self.params.coast_s

    def _windows(self, t: float, valid: Array) -> list[tuple[int, tuple[int, int, int, int]]]:
        """Search windows (robot, (x0, y0, x1, y1)) around the predicted marker of each valid
        robot, and around the last refused measurement of a robot whose jump is not confirmed
        yet (so a carried robot is measured there on the next frames, without a frame-wide
        search)."""
        idx = np.flatnonzero(valid)
        pred = self.filter.predicted(t)[idx]
        dt = np.clip(t - self.last_seen[idx], 0.0, self.params.coast_s)
        jumped = [i for i, q in enumerate(self._pending_pose) if q is not None and valid[i]]
        if jumped:
            pred = np.concatenate([pred, np.array([self._pending_pose[i] for i in jumped])])
            dt = np.concatenate([dt, np.full(len(jumped), 1 / 30)])
            idx = np.concatenate([idx, np.array(jumped, int)])
        return self.windows_at(pred, idx, dt)

    def windows_at(self, poses: Array, robots: Array, dt: Array
                   ) -> list[tuple[int, tuple[int, int, int, int]]]:
        """The search windows (robot, (x0, y0, x1, y1)) for `robots` (K,) predicted at `poses`
        (K, 3), last seen `dt` (K,) seconds before: `window_sides` marker sides, plus a margin
        and a quarter of the distance at top speed (the windows lie inside the image)."""
        if len(robots) == 0:
            return []
        robots = np.asarray(robots, int)
        h = self.heights[robots]
        s = self.sizes[robots]
        reach = (s * self.params.window_sides / 2 + self.params.window_margin_m
                 + 0.25 * self.params.max_speed_mps * np.asarray(dt, float))
        pts = np.concatenate([
            np.column_stack([poses[:, 0], poses[:, 1], h]),
            np.column_stack([poses[:, 0] + reach, poses[:, 1], h]),
            np.column_stack([poses[:, 0], poses[:, 1] + reach, h]),
        ])
        uv = self.calib.project(pts).reshape(3, len(robots), 2)
        rad = np.maximum(np.linalg.norm(uv[1] - uv[0], axis=1),
                         np.linalg.norm(uv[2] - uv[0], axis=1))
        w, hgt = self.calib.image_size
        out = []
        for i, (u, v), r in zip(robots, uv[0], rad, strict=True):
            if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(r)):
                continue
            x0, y0 = max(int(u - r), 0), max(int(v - r), 0)
            x1, y1 = min(int(u + r) + 1, w), min(int(v + r) + 1, hgt)
            if x1 - x0 >= 8 and y1 - y0 >= 8:
                out.append((int(i), (x0, y0, x1, y1)))
        return out

    def _net(self, gray: Array, t: float, wins: list[tuple[int, tuple[int, int, int, int]]],
             seen: Array) -> Array:
        """The windows of robots they did not find, searched again with OpenCV's default
        parameters: what they find is counted as a rescue, what they do not as a miss."""
        lost = [(i, w) for i, w in wins if not seen[i]]
        found = np.zeros(len(self.ids), bool)
        if not lost:
            return found
        det = self.net_detector.detect_windows(gray, [w for _, w in lost])
        found = self._ingest(gray, det, t, exclude=seen)
        robots = np.zeros(len(self.ids), bool)
        robots[[i for i, _ in lost]] = True
        self.net_rescues += int(np.count_nonzero(found & robots))
        self.net_misses += int(np.count_nonzero(robots & ~found))
        return found

    def _follow_shifted(self, gray: Array, t: float, lost: Array) -> Array:
        """Robots whose following failed, when at least `shift_min` did at once: following
        fails when the prediction is off by more than half a module, and when many are, they
        mostly are by the same (a team that turned or stopped together, a knocked camera, the
        tracker's second frame with no velocity yet). So `shift_probes` of them, spread over
        the fleet, are found in their windows, and the others followed again from their
        predictions moved by each probe's shift (pose measured less pose predicted) in turn;
        a pattern check still decides. Those still not found are left to their windows: a few
        windows and one more following instead of a window for each."""
        seen = np.zeros(len(self.ids), bool)
        idx = np.flatnonzero(lost)
        p = self.params
        if len(idx) < max(p.shift_min, 1) or p.shift_probes < 1:
            return seen
        probes = np.unique(idx[np.linspace(0, len(idx) - 1, p.shift_probes).round().astype(int)])
        pred = self.filter.predicted(t)
        dt = np.clip(t - self.last_seen[probes], 0.0, p.coast_s)
        wins = self.windows_at(pred[probes], probes, dt)
        self._frame_counts[1] += len(wins)
        if not wins:
            return seen
        seen = self._ingest(gray, self.detector.detect_windows(gray, [w for _, w in wins]), t)
        shifts: list[Array] = []
        for i, gap in zip(probes, dt, strict=True):
            d = self.filter.x[i] - pred[i]
            d[2] = wrap(d[2])
            measured = seen[i] and self.filter.t[i] == t  # not refused as a jump
            within = np.hypot(d[0], d[1]) <= p.jump_m + p.max_speed_mps * gap
            if measured and within and all(np.abs(d - q).max() > 1e-3 for q in shifts):
                shifts.append(d)
        for d in shifts:
            rest = lost & ~seen
            if not np.any(rest):
                break
            got = self._follow(gray, t, rest, d)
            self._frame_counts[0] += int(np.count_nonzero(got))
            seen |= got
        return seen

    def _follow(self, gray: Array, t: float, which: Array, shift: Array | None = None) -> Array:
        """Measure robots `which` from their predicted poses (moved by `shift` (3,) if given),
        verified by their pattern."""
        seen = np.zeros(len(self.ids), bool)
        idx = np.flatnonzero(which)
        if len(idx) == 0:
            return seen
        pred = self.filter.predicted(t)[idx]
        if shift is not None:
            pred = pred + shift
            pred[:, 2] = wrap(pred[:, 2])
        poses, side, ok = follow(gray, self.calib, pred, self.ids[idx], self.sizes[idx],
                                 self.heights[idx])
        ok &= np.abs(side / self.sizes[idx] - 1) <= self.params.size_tolerance
        if np.any(ok):
            self.filter.update(idx[ok], poses[ok], t)
            self.last_seen[idx[ok]] = t
            seen[idx[ok]] = True
            for i in idx[ok]:  # where predicted: any jump seen before was not a move
                self._pending[i] = 0
                self._pending_pose[i] = None
        return seen

    def _ingest(self, gray: Array, det: Detections, t: float,
                exclude: Array | None = None) -> Array:
        """Turn detections into measurements, gate them and update the filter (robots in
        `exclude` were measured already in this frame)."""
        n = len(self.ids)
        seen = np.zeros(n, bool)
        rows, robots = [], []
        for k, mid in enumerate(det.ids):
            i = self._index.get(int(mid))
            if i is None:
                self.unknown_ids += 1
                self.unknown_by_id[int(mid)] = self.unknown_by_id.get(int(mid), 0) + 1
                continue
            if exclude is not None and exclude[i]:
                continue
            rows.append(k)
            robots.append(i)
        if not rows:
            return seen
        corners = det.corners[rows]
        ri = np.array(robots)
        init, side = plane_poses(self.calib, corners, self.sizes[ri], self.heights[ri])
        poses = init
        if self.params.refine:
            fine, fine_side = refine_poses(gray, self.calib, corners, init, self.sizes[ri],
                                           self.heights[ri])
            near = np.linalg.norm(fine[:, :2] - init[:, :2], axis=1) < 0.25 * self.sizes[ri]
            good = np.all(np.isfinite(fine), axis=1) & near
            poses = np.where(good[:, None], fine, init)
            side = np.where(good, fine_side, side)
        ok = np.all(np.isfinite(poses), axis=1) & (
            np.abs(side / self.sizes[ri] - 1) <= self.params.size_tolerance)
        self.rejected_size += int(np.count_nonzero(~ok))
        upd_i, upd_p = [], []
        gated: set[int] = set()
        fit = np.abs(side / self.sizes[ri] - 1)
        for j in sorted(np.flatnonzero(ok), key=lambda j: fit[j]):
            i = int(ri[j])
            if i in gated:  # one measurement a robot: the one of the best fitting size
                continue
            gated.add(i)
            verdict = self._gate(i, poses[j], t)
            if verdict == "update":
                upd_i.append(i)
                upd_p.append(poses[j])
            if verdict != "reject":
                seen[i] = True
                self.last_seen[i] = t
        if upd_i:
            self.filter.update(np.array(upd_i), np.array(upd_p), t)
        return seen

    def _gate(self, i: int, pose: Array, t: float) -> str:
        """"update", "reset" (track restarted at `pose`) or "reject" (a jump) for robot i.

        A measurement is a jump if it lies further from the prediction than the robot could
        have gone; `accept_after` consistent jumps in a row mean it really moved (was carried).
        """
        p = self.params
        if not self._valid(t)[i] or not self.filter.initialised[i]:
            self.filter.reset(i, pose, t)
            self._pending[i] = 0
            return "reset"
        pred = self.filter.predicted(t)[i]
        dt = max(t - self.last_seen[i], 0.0)
        if np.hypot(*(pose[:2] - pred[:2])) > p.jump_m + p.max_speed_mps * dt:
            prev = self._pending_pose[i]
            consistent = prev is not None and np.hypot(*(pose[:2] - prev[:2])) < p.jump_m
            self._pending[i] = self._pending[i] + 1 if consistent else 1
            self._pending_pose[i] = pose
            if self._pending[i] >= p.accept_after:
                self.filter.reset(i, pose, t)
                self._pending[i] = 0
                self._pending_pose[i] = None
                return "reset"
            self.rejected_jumps += 1
            return "reject"
        self._pending[i] = 0
        self._pending_pose[i] = None
        return "update"

    def _result(self, t: float, seen: Array, full: bool, strip: int = -1,
                idle: bool = False) -> TrackResult:
        """The filter's state at time t as a TrackResult."""
        valid = self._valid(t) & self.filter.initialised
        poses = self.filter.predicted(t)
        # A pose measured in this very frame is reported as filtered at that time.
        vel = self.filter.v.copy()
        poses[:, 2] = wrap(poses[:, 2] - self.mount_yaw)
        return TrackResult(
            t=t,
            poses=poses,
            velocities=vel,
            seen=seen,
            valid=valid,
            age_s=t - self.last_seen,
            unknown_ids=self.unknown_ids,
            rejected_jumps=self.rejected_jumps,
            rejected_size=self.rejected_size,
            full_frame=full,
            unknown_by_id=dict(self.unknown_by_id),
            strip=strip,
            idle_scan=idle,
            net_rescues=self.net_rescues,
            net_misses=self.net_misses,
            shift_followed=self._frame_counts[0],
            window_searched=self._frame_counts[1],
        )


def strips(calib: CameraCalibration, sizes: Array, heights: Array, count: int
           ) -> list[tuple[int, int]]:
    """`count` vertical strips (x0, x1) covering the image, overlapping so that any marker of
    the given sizes and heights lies whole inside at least one of them, wherever it is seen."""
    w, h = calib.image_size
    count = max(1, int(count))
    if count == 1:
        return [(0, w)]
    # Widest image extent of a marker (turned 45 degrees) over a grid of places in the image.
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 7), np.linspace(0, h - 1, 5))
    px = np.column_stack([gu.ravel(), gv.ravel()])
    extent = 0.0
    for size, height in {(float(a), float(b)) for a, b in zip(sizes, heights, strict=True)}:
        centre = intersect_plane(calib, px, height)
        ok = np.all(np.isfinite(centre), axis=1)
        if not np.any(ok):
            continue
        r = size / np.sqrt(2.0)
        pts = np.concatenate([centre[ok] + np.array([dx, dy, 0.0])
                              for dx, dy in ((r, 0), (-r, 0), (0, r), (0, -r))])
        u = calib.project(pts)[:, 0].reshape(4, -1)
        extent = max(extent, float(np.nanmax(u.max(axis=0) - u.min(axis=0))))
    overlap = int(np.ceil(1.2 * extent)) + 4  # blur, motion within a frame, border pixels
    edges = np.linspace(0, w, count + 1).round().astype(int)
    # A marker whose left edge is in [a, b) lies whole in [a - 4, b + overlap).
    return [(max(int(a) - 4, 0), min(int(b) + overlap, w))
            for a, b in itertools.pairwise(edges)]
