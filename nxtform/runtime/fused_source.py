"""The flight's pose source when camera agents see the floor: their frames fused, one track a
robot whichever camera sees it.

`FusedPoseSource` subscribes to every camera agent of the fleet (`nxtform.agents.poses`),
checks each message as the brick agents' are (the fleet's key, newer, fresh) and keeps each
camera's newest sighting of each robot. A read gives, per robot, the blend
(`vision.fusion.fuse`: inverse variance, the variance growing towards the image's edge) of its
sightings of the newest capture time any camera has of it, and those within `sync_ns` before it
(cameras on one frame grid have the same capture time; free-running ones are a fraction of a
period apart); older sightings are dropped, so a camera that lost the robot does not hold it
back: the freshest wins. The robot's track is its name, not a camera's: a robot that crosses
from one view to the next is measured by both in the overlap and keeps its pose, and it is valid
while some camera saw it within `coast_s`. Zenoh's callback only files what came (a lock, no
work); a read's wait is bounded.

The loop is phased to the cameras as the one-camera loop is to its camera
(`TrackerPoseSource.phase_to_camera`): `phase_to_cameras` measures the cameras' period and how
long after capture each one's messages are filed, and starts the loop just before the last of a
round of them is due; a read then waits (at most `wait_s`, only when a capture is due within
it) until every camera alive has filed a capture newer than the last read's, so each tick takes
a fresh capture of every camera rather than reusing one. Counted: `reads`, `stale_reads` (a
tick that found no newer capture: one reused), `partial_reads` (some camera had none newer).

On held time (`fly --fast`, `hold`) the world publishes a frame only as the controller moves
time, and after each advance the controller waits (bounded) until every camera alive has
reported the newest frame published (`wait_published`), so each camera agent tracks every
frame it is shown and a tick always has each camera's newest; a message is then taken in
order whatever its wall-clock age.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from typing import Any

import numpy as np

from nxtform.agents import wire
from nxtform.agents.hosts import Link
from nxtform.agents.poses import PoseFrame, Sighting, camera_alive_key, poses_key
from nxtform.agents.session import direct
from nxtform.reading import PoseReading
from nxtform.timebase import NS_PER_S, ns_to_s
from nxtform.vision.fusion import fuse, fuse_rates

KEEP_FRAMES = 64  # capture times kept for `at_capture` (about 2 s at 30 fps)
PHASE_FRAMES = 8  # each camera's frames `phase_to_cameras` measures (as the tracker's warm-up)
# The loop starts this long before the due time of the last message of a round, so that its
# read finds that message the moment it is filed rather than the message waiting for a tick.
PHASE_LEAD_NS = 1_000_000


class FusedPoseSource:
    """Poses of `names` from the camera agents `cameras` of `net`'s fleet, fused."""

    def __init__(self, net: Link, cameras: list[str], names: list[str], session: Any,
                 coast_s: float = 0.5, sync_ns: int = NS_PER_S // 60,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 close_session: bool = True, wait_s: float = 0.0) -> None:
        self.net, self.cameras, self.names, self.session = net, list(cameras), list(names), session
        self.coast_s, self.sync_ns = coast_s, int(sync_ns)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.guards = {c: wire.Guard(net.key, net.max_age_ms * NS_PER_S // 1000) for c in cameras}
        self.alive: dict[str, bool] = dict.fromkeys(cameras, False)
        self.last_frame: dict[str, int] = dict.fromkeys(cameras, -1)
        # robot -> camera -> (capture ns, sighting): each camera's newest of each robot
        self._latest: list[dict[str, tuple[int, Sighting]]] = [{} for _ in self.names]
        self._frames: OrderedDict[int, dict[str, PoseFrame]] = OrderedDict()
        self.unknown_robots = 0  # sightings of robots not flown (counted, not used)
        # The capture times' clock (the loop's: a dry run's world clock, else monotonic), and
        # each camera's pose age when its messages were filed: capture -> here (ms).
        self.clock_ns = clock_ns
        self.age_ms: dict[str, deque[float]] = {c: deque(maxlen=4096) for c in cameras}
        # False: the session is shared (the controller's one, that its brick agents' links
        # use too: one session can listen on the hosts file's endpoint) and closed by its owner.
        self.close_session = close_session
        self._cond = threading.Condition()
        self._subs: list[Any] = []
        # What the flight's loop reads of a pose source (`runtime.pipeline.TrackerPoseSource`'s
        # names): the newest capture time read (s), reads that found a newer one or none, and
        # robot-ticks not valid. No image and no tracker result here: the agents have those.
        self.newest_ns: int | None = None  # newest capture time filed, of any camera
        self.t_capture = -math.inf
        self.frames_used = 0
        self.stale_reads = 0
        self.unseen_robot_ticks = 0
        self.last_image: Any = None
        self.last: Any = None
        # Phasing (`phase_to_cameras`): the cameras' period, each one's filing lag after capture
        # (ns), the longest a read waits for a due capture (s; 0: never waits), what each
        # camera's newest capture was at the last read, and each camera's last (capture, filed).
        self.wait_s = float(wait_s)
        self.camera_period_ns: int | None = None
        self.lag_ns: dict[str, int] = {}
        self.newest_by_camera: dict[str, int] = {}
        self._used: dict[str, int] = {}
        self._filed: dict[str, deque[tuple[int, int]]] = {c: deque(maxlen=2 * PHASE_FRAMES)
                                                          for c in cameras}
        self.reads = 0
        self.partial_reads = 0
        self.wait_ms: deque[float] = deque(maxlen=4096)
        # Held time (`hold`): waits for a published frame, and those a camera alive missed.
        self.held = False
        self.held_waits = 0
        self.held_timeouts = 0
        self._given_up = -1  # the newest frame waited for in vain: not waited for again

    def start(self) -> FusedPoseSource:
        fleet = self.net.fleet
        self._subs.append(self.session.declare_subscriber(poses_key(fleet, "*"),
                                                           direct(self._on_poses)))
        self._subs.append(self.session.liveliness().declare_subscriber(
            camera_alive_key(fleet, "*"), self._on_alive, history=True))
        return self

    def _camera_of(self, key_expr: str) -> str | None:
        parts = key_expr.split("/")
        return parts[3] if len(parts) == 5 and parts[3] in self.guards else None

    def _on_alive(self, sample: Any) -> None:
        cam = self._camera_of(str(sample.key_expr))
        if cam is not None:
            import zenoh

            with self._cond:
                self.alive[cam] = sample.kind == zenoh.SampleKind.PUT
                self._cond.notify_all()

    def _on_poses(self, sample: Any) -> None:
        key = str(sample.key_expr)
        cam = self._camera_of(key)
        if cam is None:
            return
        att = sample.attachment
        with self._cond:
            g = self.guards[cam]
            body = g.open(key, sample.payload.to_bytes(), att.to_bytes() if att else None)
            pf = PoseFrame.parse(body) if body is not None else None
            if body is None:
                return
            if pf is None or pf.camera != cam:
                g.foreign()
                return
            if g.fresh(pf.seq, check_age=not self.held) is None:
                return
            self.file(self.on_loop_clock(pf))

    def on_loop_clock(self, pf: PoseFrame) -> PoseFrame:
        """`pf` with its capture time on the loop's clock: a `wall` one (a camera on another
        host) moved by the offset between this host's wall clock and the loop's, read now; a
        `host` one is on it already (one host: the same clock)."""
        if pf.clock != "wall":
            return pf
        t = pf.t_capture_ns - time.time_ns() + self.clock_ns()
        return dataclasses.replace(pf, t_capture_ns=t, clock="host")

    def file(self, pf: PoseFrame) -> None:
        """Keep one camera's frame (under the lock): its sightings, its index."""
        for name, s in pf.robots.items():
            i = self.index.get(name)
            if i is None:
                self.unknown_robots += 1
                continue
            self._latest[i][pf.camera] = (pf.t_capture_ns, s)
        self._frames.setdefault(pf.t_capture_ns, {})[pf.camera] = pf
        while len(self._frames) > KEEP_FRAMES:
            self._frames.popitem(last=False)
        self.last_frame[pf.camera] = max(self.last_frame[pf.camera], pf.frame)
        if self.newest_ns is None or pf.t_capture_ns > self.newest_ns:
            self.newest_ns = pf.t_capture_ns
        if pf.t_capture_ns > self.newest_by_camera.get(pf.camera, -1):
            self.newest_by_camera[pf.camera] = pf.t_capture_ns
        now = self.clock_ns()
        self.age_ms[pf.camera].append((now - pf.t_capture_ns) / 1e6)
        self._filed[pf.camera].append((pf.t_capture_ns, now))
        self._cond.notify_all()

    def wait_frame(self, k: int, timeout_s: float, cameras: list[str] | None = None) -> bool:
        """Wait (bounded) until each of `cameras` (default: every one alive) has reported
        frame `k` or a later one; on held time, what the world's next step waits for."""
        def done() -> bool:
            want = cameras if cameras is not None else self._alive_cameras()
            return bool(want) and self._reported(k, want)

        with self._cond:
            return self._cond.wait_for(done, timeout_s)

    def _alive_cameras(self) -> list[str]:
        return [c for c in self.cameras if self.alive[c]]

    def _reported(self, k: int, cameras: list[str]) -> bool:
        """Each of `cameras` has reported frame `k` or a later one (under the lock)."""
        return all(self.last_frame[c] >= k for c in cameras)

    def hold(self) -> None:
        """Held time from here: messages taken in order whatever their age (the world waits
        for them), and `wait_published` after every advance."""
        self.held = True

    def wait_alive(self, timeout_s: float) -> bool:
        """Until every camera agent's liveliness token is there (bounded, wall time)."""
        with self._cond:
            return self._cond.wait_for(lambda: all(self.alive.values()), timeout_s)

    def wait_published(self, k: int, timeout_s: float) -> bool:
        """Held time, after an advance: wait (bounded, wall time) until every camera alive has
        reported frame `k` (the newest the world published) or a later one; at once when no
        camera is alive. A wait that ends without them is counted (`held_timeouts`), and that
        frame is not waited for again (an advance that published nothing new asks for it)."""
        if k < 0 or k <= self._given_up:
            return True
        with self._cond:
            self.held_waits += 1
            if self._cond.wait_for(lambda: self._reported(k, self._alive_cameras()), timeout_s):
                return True
            self.held_timeouts += 1
            self._given_up = k
            return False

    def capture_times(self) -> list[int]:
        """The capture times of the frames kept (oldest first)."""
        with self._cond:
            return list(self._frames)

    def sightings_at(self, t_ns: int) -> dict[str, dict[str, Sighting]]:
        """Camera -> robot -> its sighting, of the frames of exactly capture time `t_ns`."""
        with self._cond:
            return {c: dict(pf.robots) for c, pf in sorted(self._frames.get(t_ns, {}).items())}

    def at_capture(self, t_ns: int) -> dict[str, tuple[Sighting, tuple[str, ...]]]:
        """Each robot's blend of the sightings of exactly capture time `t_ns`, with the
        cameras that saw it (a frame of the shared grid, as the tests look at it)."""
        frames = self.sightings_at(t_ns)
        out = {}
        for name in self.names:
            seen = [(c, robots[name]) for c, robots in frames.items() if name in robots]
            if seen:
                out[name] = (blend([s for _, s in seen]), tuple(c for c, _ in seen))
        return out

    def phase_to_cameras(self, lead_ns: int, wait_s: float, timeout_s: float = 2.0) -> int:
        """The loop's start (ns on the capture times' clock, at least `lead_ns` from now): just
        before the last camera of a round is due to be filed, measured over each camera's
        last `PHASE_FRAMES` frames (waited for, bounded by `timeout_s`). From then a read
        waits up to `wait_s` for a capture that is due (`read`)."""
        t_end = time.monotonic() + timeout_s
        with self._cond:
            while (any(len(self._filed[c]) < PHASE_FRAMES for c in self.cameras if self.alive[c])
                   and time.monotonic() < t_end):
                self._cond.wait(max(0.0, t_end - time.monotonic()))
            filed = {c: list(self._filed[c]) for c in self.cameras if len(self._filed[c]) > 1}
        self.wait_s = float(wait_s)
        earliest_ns = self.clock_ns() + lead_ns
        gaps = [b[0] - a[0] for f in filed.values() for a, b in itertools.pairwise(f)
                if b[0] > a[0]]
        if not gaps:
            return earliest_ns
        period = int(np.median(gaps))
        self.camera_period_ns = period
        self.lag_ns = {c: int(np.percentile([fn - cn for cn, fn in f], 25))
                       for c, f in filed.items()}
        # Each camera's due time, as a phase of the period; the round's last is the one before
        # the widest gap between them (one camera, or cameras on one grid: that camera's).
        due = {c: f[-1][0] + self.lag_ns[c] for c, f in filed.items()}
        ref = min(due.values())
        phases = sorted((d - ref) % period for d in due.values())
        widest = max(range(len(phases)),
                     key=lambda k: (phases[(k + 1) % len(phases)] - phases[k]) % period
                     or period)
        start = ref + phases[widest] - PHASE_LEAD_NS
        if start < earliest_ns:
            start += -(-(earliest_ns - start) // period) * period
        return start

    def _wait_fresh(self) -> None:
        """Wait (at most `wait_s`, only when one is due within it) until every camera alive has
        filed a capture newer than at the last read. Recorded: how long it waited (ms)."""
        period = self.camera_period_ns
        if self.wait_s <= 0 or period is None:
            return
        w0 = time.monotonic()
        with self._cond:
            def behind() -> list[str]:
                return [c for c in self.cameras if self.alive[c]
                        and self.newest_by_camera.get(c, -1) <= self._used.get(c, -1)]

            late = behind()
            if not late:
                return
            now = self.clock_ns()
            due = max(self.newest_by_camera.get(c, now) + period + self.lag_ns.get(c, 0)
                      for c in late)
            # Not due within the wait, or overdue by more than a period (a camera that stalls
            # is not waited for every tick): no wait.
            if due - now > self.wait_s * NS_PER_S or now - due > period:
                return
            t_end = w0 + self.wait_s
            while behind() and time.monotonic() < t_end:
                self._cond.wait(max(0.0, t_end - time.monotonic()))
        self.wait_ms.append((time.monotonic() - w0) * 1e3)

    def read(self, t: float) -> PoseReading:
        """Every robot's freshest blend, at the newest capture time of them all (a robot last
        seen earlier is predicted there with its blended velocity, as the tracker predicts a
        coasting one); valid while seen within `coast_s` of `t` (seconds on the capture
        times' clock). Once phased, first waits (bounded) for a capture that is due."""
        n = len(self.names)
        poses, valid = np.zeros((n, 3)), np.zeros(n, bool)
        self._wait_fresh()
        self.reads += 1
        with self._cond:
            latest = [list(d.values()) for d in self._latest]
            if any(self.alive[c] and self.newest_by_camera.get(c, -1) <= self._used.get(c, -1)
                   for c in self.cameras):
                self.partial_reads += 1
            self._used = dict(self.newest_by_camera)
        newest = [max((tn for tn, _ in got), default=None) for got in latest]
        seen_at = [tn for tn in newest if tn is not None]
        if not seen_at:
            self.stale_reads += 1
            self.unseen_robot_ticks += n
            return PoseReading(poses, t, valid)
        t_ref = max(seen_at)
        for i, (got, tn) in enumerate(zip(latest, newest, strict=True)):
            if tn is None:
                continue
            b = blend([s for tk, s in got if tk >= tn - self.sync_ns])
            dt = ns_to_s(t_ref - tn)
            poses[i] = (b.x + b.vx * dt, b.y + b.vy * dt, b.theta + b.omega * dt)
            valid[i] = t - ns_to_s(tn) <= self.coast_s
        t_cap = ns_to_s(t_ref)
        if t_cap > self.t_capture:
            self.frames_used += 1
        else:
            self.stale_reads += 1
        self.t_capture = t_cap
        self.unseen_robot_ticks += int(n - np.count_nonzero(valid))
        return PoseReading(poses, t_cap, valid)

    # -------------------------------------------------------- what the flight's loop asks

    def silent_for(self, now: float) -> float:
        """Seconds (on the capture times' clock) since the newest capture any camera sent: the
        loop stops the robots when every camera has been silent too long."""
        newest = self.newest_ns
        return math.inf if newest is None else now - ns_to_s(newest)

    def catch_up(self) -> bool:
        """Nothing waits to be taken: messages are filed as they come (the one-camera source
        takes a frame left in its ring here)."""
        return False

    def last_seen_s(self) -> np.ndarray:
        """Each robot's newest capture time of any camera (s), -inf when never seen."""
        with self._cond:
            got = [max((tn for tn, _ in d.values()), default=None) for d in self._latest]
        return np.array([-math.inf if tn is None else ns_to_s(tn) for tn in got])

    def wait_first(self, timeout_s: float, cameras: list[str] | None = None) -> bool:
        """Wait (bounded) until each of `cameras` (default: all) has sent a frame."""
        return self.wait_frame(0, timeout_s, cameras if cameras is not None else self.cameras)

    def wait_all_seen(self, timeout_s: float) -> list[str]:
        """Wait (bounded) until some camera has measured every robot; returns those none has."""
        t_end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = [n for n, d in zip(self.names, self._latest, strict=True) if not d]
                left = t_end - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._cond.wait(left)

    def summary(self) -> dict[str, Any]:
        """The cameras' figures for summary.json: pose ages, rejected messages, frames."""
        return {"fused_from": list(self.cameras), "alive": dict(self.alive),
                "pose_age_ms": self.ages(), "rejected": self.rejected(),
                "last_frame": dict(self.last_frame), "unknown_robots": self.unknown_robots,
                "frames_used": self.frames_used, "stale_ticks": self.stale_reads,
                "unseen_robot_ticks": self.unseen_robot_ticks, "phasing": self.phasing(),
                "held": ({"waits": self.held_waits, "timeouts": self.held_timeouts}
                         if self.held else None)}

    def phasing(self) -> dict[str, Any]:
        """How the loop met the cameras: ticks (reads), captures reused (ticks with no newer
        capture) and their share, ticks some camera had none newer, the wait for a due one."""
        w = list(self.wait_ms)
        return {"reads": self.reads, "captures_reused": self.stale_reads,
                "reused_per_tick": round(self.stale_reads / self.reads, 4) if self.reads else None,
                "partial_reads": self.partial_reads,
                "camera_period_ms": (None if self.camera_period_ns is None
                                     else self.camera_period_ns / 1e6),
                "lag_ms": {c: v / 1e6 for c, v in self.lag_ns.items()},
                "wait_s": self.wait_s,
                "waited_ms": {"n": len(w), "p50": float(np.percentile(w, 50)) if w else None,
                              "p99": float(np.percentile(w, 99)) if w else None}}

    def ages(self) -> dict[str, dict[str, float | int | None]]:
        """Each camera's pose age (capture -> filed here, ms): count, p50, p99."""
        with self._cond:
            got = {c: list(d) for c, d in self.age_ms.items()}
        return {c: {"n": len(a), "p50": float(np.percentile(a, 50)) if a else None,
                    "p99": float(np.percentile(a, 99)) if a else None} for c, a in got.items()}

    def rejected(self) -> dict[str, dict[str, int]]:
        return {c: dict(g.rejected) for c, g in self.guards.items()}

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        if self.close_session:
            self.session.close()


def blend(sightings: list[Sighting]) -> Sighting:
    """One robot's sightings (at least one) blended: pose by `fuse`, velocity by the same
    weights (`fuse_rates`)."""
    f = fuse((s.x, s.y, s.theta, s.sigma_m) for s in sightings)
    assert f is not None
    return Sighting(*f, *fuse_rates((s.vx, s.vy, s.omega, s.sigma_m) for s in sightings))
