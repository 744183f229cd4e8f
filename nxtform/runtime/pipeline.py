"""The whole loop's source and sink: camera frames through the tracker in, links to bricks out.

`TrackerPoseSource` is the flight's `PoseSource`: each tick it takes the newest camera frame
(waiting a few ms at most when the next one is due), runs the tracker on it on the loop thread
(that is the measurement), and hands the poses with the frame's capture time. A robot whose
marker has not been seen for longer than the tracker's coasting time is not valid: the flight
commands it to stand still. `LinkSink` is the `CommandSink`: it hands each robot's powers to its
link's mailbox (never blocking) and records the end-to-end latency, frame capture to command
handed to the link. `LoopWatchdog` is a thread that brakes every robot if the loop itself stops
ticking (a tick stuck in something that ought to have had a timeout).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from nxtform.drive.nxt_link import LinkSet
from nxtform.geometry import Array
from nxtform.reading import PoseReading
from nxtform.runtime.lifecycle import RunEndedError
from nxtform.timebase import ns_to_s, s_to_ns
from nxtform.vision.camera import FrameSource
from nxtform.vision.tracker import Tracker, TrackResult


class TrackerPoseSource:
    """Newest frame -> tracker -> poses at the frame's capture time, one read per tick."""

    def __init__(self, frames: FrameSource, tracker: Tracker, period_s: float,
                 wait_s: float | None = None, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.frames = frames
        self.tracker = tracker
        self.period_s = period_s
        # How long a tick waits for a frame that is due (the loop is phased to just after the
        # camera's frames arrive; this absorbs their jitter and costs nothing when on time).
        self.wait_s = 0.25 * period_s if wait_s is None else wait_s
        self.clock = clock
        # The camera's period and how long after capture its frames arrive (measured by the
        # caller as the run starts; until then: the loop's period, no lag).
        self.camera_period_s = period_s
        self.arrival_lag_s = 0.0
        self.last: TrackResult | None = None
        self.t_capture = -math.inf  # capture time of the newest frame used
        self.t_received = -math.inf  # when it was taken from the camera (monotonic)
        self.frames_used = 0
        self.last_image: object | None = None  # the newest frame used, for the live view
        self.stale_reads = 0  # ticks that found no new frame and reused the last one
        self.unseen_robot_ticks = 0  # robot-ticks with a robot not valid (stopped)
        self.track_ms: list[float] = []

    def prime(self, timeout_s: float) -> TrackResult | None:
        """Take one frame and track it (the first search is of the whole frame: slow)."""
        frame = self.frames.read(timeout_s)
        if frame is None:
            return None
        self._use(frame)
        return self.last

    def _use(self, frame: object) -> None:
        w0 = time.perf_counter()
        self.last = self.tracker.update(frame.image, frame.t_capture)  # type: ignore[attr-defined]
        self.last_image = frame.image  # type: ignore[attr-defined]
        self.track_ms.append((time.perf_counter() - w0) * 1e3)
        self.t_capture = frame.t_capture  # type: ignore[attr-defined]
        self.t_received = self.clock()
        self.frames_used += 1

    def read(self, t: float) -> PoseReading:
        frame = self.frames.read(0.0)
        newest = frame.t_capture if frame is not None else self.t_capture
        # A newer frame due within the wait is worth waiting for: the loop is phased to take
        # each frame as it arrives, and one found waiting is a period old.
        due = newest + self.camera_period_s + self.arrival_lag_s
        if due - self.clock() <= self.wait_s:
            newer = self.frames.read(self.wait_s)
            if newer is not None:
                frame = newer
        if frame is not None:
            self._use(frame)
        else:
            self.stale_reads += 1
        n = len(self.tracker.ids)
        if self.last is None:
            return PoseReading(np.zeros((n, 3)), t, np.zeros(n, bool))
        valid = (self.last.valid & self.tracker.filter.initialised
                 & ((t - self.tracker.last_seen) <= self.tracker.params.coast_s))
        self.unseen_robot_ticks += int(n - np.count_nonzero(valid))
        return PoseReading(self.last.poses.copy(), self.t_capture, valid)

    def warm(self, now: Callable[[], float]) -> tuple[list[float], list[float]]:
        """Track a first frame and 8 more (the tracker's first search is of the whole frame);
        returns each frame's arrival lag after its capture, and its capture time."""
        if self.prime(5.0) is None:
            raise RunEndedError("failed: the camera gave no frame within 5 s", device=True)
        lags, caps = [], []
        for _ in range(8):
            frame = self.frames.read(1.0)
            if frame is None:
                raise RunEndedError("failed: the camera stopped giving frames while starting",
                                    device=True)
            lags.append(now() - frame.t_capture)  # type: ignore[attr-defined]
            caps.append(frame.t_capture)  # type: ignore[attr-defined]
            self._use(frame)
        seen = self.last.seen if self.last is not None else np.zeros(0, bool)
        if not np.all(seen):
            missing = [r.name for r, s in zip(self.tracker.fleet.robots, seen, strict=True)
                       if not s]
            print(f"nxtform fly: not in view of the camera: {', '.join(missing)} (they stay "
                  "stopped until seen)", file=sys.stderr)
        return lags, caps

    def phase_to_camera(self, period_s: float, now: Callable[[], float]) -> tuple[int, float]:
        """Warm the tracker, measure when frames arrive after their capture time, and pick the
        loop's start just before the next arrival. Returns (start ns, track ms)."""
        lags, caps = self.warm(now)
        cam_period = float(np.median(np.diff(caps))) if len(caps) > 1 else period_s
        self.camera_period_s = cam_period
        self.arrival_lag_s = float(np.percentile(lags, 25))
        # A little before the usual arrival: the tick's read then takes the frame the moment
        # it is there (its wait is bounded), rather than the frame waiting for the tick.
        start = caps[-1] + self.arrival_lag_s - 0.001
        while start < now() + 0.05:
            start += cam_period
        return s_to_ns(start), float(np.median(self.track_ms[-8:]))

    def phase_to_publication(self, now: Callable[[], float],
                             next_publication_ns: Callable[[], int], frame_period_ns: int,
                             publish_lag_ns: int) -> tuple[int, float]:
        """On held time: warm the tracker, and start the loop exactly at the next frame's
        publication, the integer time the world itself publishes it at, so that the loop's
        own wait (one advance) brings each frame. Returns (start ns, track ms)."""
        self.warm(now)
        self.camera_period_s = ns_to_s(frame_period_ns)
        self.arrival_lag_s = ns_to_s(publish_lag_ns)
        return next_publication_ns(), float(np.median(self.track_ms[-8:]))

    def catch_up(self) -> bool:
        """Take a frame already waiting, if any (after a stall of this process): True if one."""
        frame = self.frames.read(0.0)
        if frame is None:
            return False
        self._use(frame)
        return True

    def silent_for(self, now: float) -> float:
        """Seconds since a frame last came from the camera."""
        return now - self.t_received


class LinkSink:
    """Powers to the links' mailboxes; end-to-end latency measured at the hand-over."""

    def __init__(self, links: LinkSet, source: TrackerPoseSource,
                 clock: Callable[[], float] = time.monotonic, modelled_s: float = 0.0) -> None:
        self.links = links
        self.source = source
        self.clock = clock
        # On held time (lockstep) the tick's computing takes no time on the clock; the world
        # models it as this delay, which is added here so the latency means the same thing.
        self.modelled_s = modelled_s
        self.latency_s: list[float] = []
        self.stopped = False

    def send(self, powers: Array, t: float) -> None:
        self.links.command(np.asarray(powers))
        self.latency_s.append(self.clock() - self.source.t_capture + self.modelled_s)

    def up_mask(self) -> Array:
        """Robots whose brick link is up: a robot whose link is down is out of the formation."""
        return self.links.up_mask()

    def stop_all(self) -> None:
        """Brake every robot (bounded: each link's brake is queued, then waited for together)."""
        self.stopped = True
        self.links.stop_all()


class LoopWatchdog:
    """Brakes every robot and asks the loop to end if no tick finishes for `stall_s`."""

    def __init__(self, links: LinkSet, stop_loop: Callable[[], None], stall_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.links = links
        self.stop_loop = stop_loop
        self.stall_s = stall_s
        self.clock = clock
        self.last_beat = clock()
        self.fired = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="loop-watchdog", daemon=True)

    def beat(self) -> None:
        """Called by the loop after every tick."""
        self.last_beat = self.clock()

    def __enter__(self) -> LoopWatchdog:
        self.last_beat = self.clock()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            if not self.fired and self.clock() - self.last_beat > self.stall_s:
                self.fired = True
                self.stop_loop()
                self.links.stop_all()
