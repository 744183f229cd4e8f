"""The physical world of the whole-loop dry run, as a process of its own.

`python -m hw_mock --scenario scenario.json` (`hw_mock/__main__.py`; `nxtform world` writes the
scenario and starts it) runs, until SIGINT/SIGTERM:
- the World (robots, motors), advanced in real time by a physics thread every few milliseconds
  (and by the bricks and the camera whenever they touch it), which also samples the true poses;
- the mock bricks on ptys (`MockBrickFarm` with Bluetooth timing), one thread each;
- the synthetic camera, rendering at `--fps` into a shared-memory frame ring
  (`nxtform.vision.frame_bus`), frame k stamped with the world's clock (`hw_mock.clock`, integer
  ns) at mid-exposure on the grid t0 + k / fps (`hw_mock.schedule`) and published once its
  exposure has ended and it is drawn (about 1 + 3 to 6 ms after that time); a floor seen by
  several cameras (`cameras.json` in the run folder) has one camera and ring each, every frame
  of every camera drawn at the same grid time (`camera_rings.json` says where);
- a control socket (`hw_mock.control_server`) for what a lab has but the robots' controller
  does not: ground truth, motor states as the bricks applied them, faults (camera off), mission
  events acted out (a robot lost or back, an obstacle put down: `hw_mock.world_events`), and
  lockstep: a controller on simulated time (`nxtform fly --dry-run --fast`) holds the world's
  clock and moves it tick by tick (`hw_mock.lockstep`; the world runs free again when that
  controller goes).

nxtform reaches the world only as it would reach hardware: the bricks through nxt-python on the
pty paths, the camera through the frame ring. Everything it needs to find them is written to
`<run dir>/world.json` (removed when the world ends). Started by nxtform
(`nxtform.simlink.world.spawn_world`), the world outlives its parent by `--linger-s` seconds,
so a killed controller leaves a world whose robots the brick-side lease must stop; started by
hand it runs until told to stop.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hw_mock.brick import MockBrickFarm, MockBrickServer
from hw_mock.bt_timing import BtTiming
from hw_mock.camera import SyntheticCamera
from hw_mock.clock import WorldClock
from hw_mock.control_server import ControlServer
from hw_mock.firmware import SETOUTPUTSTATE
from hw_mock.frame_prep import FramePrepper
from hw_mock.lockstep import RENDER_MODEL_NS
from hw_mock.schedule import Grid
from hw_mock.truth import contact_summary
from hw_mock.wiring import RobotWiring
from hw_mock.world import PORTS, MotorModel, RobotBody, World, WorldParams
from hw_mock.world_events import apply_world_event
from nxtform.rt import ThreadPriority, raise_priority, realtime_thread
from nxtform.scenario.wire import WorldInfo, WorldScenario
from nxtform.scenario.world_file_cameras import (
    RINGS_FILE,
    CameraRing,
    WorldCamera,
    read_world_cameras,
    write_camera_rings,
)
from nxtform.timebase import NS_PER_S, ns_to_s, period_ns, s_to_ns
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.frame_bus import FrameBusWriter

PHYSICS_PERIOD_S = 0.002
TRUTH_HZ = 100.0
# While a controller holds the clock the free-running threads sleep on its release (this
# long at a time, so that a world stopping is noticed).
HELD_WAIT_S = 0.1
TRUTH_KEEP_S = 900.0


# ------------------------------------------------------------------------------ the world


@dataclass
class WorldOptions:
    scenario: WorldScenario  # the robots, the arena, their start poses, the seed
    camera: Path
    fps: float
    exposure_s: float
    run_dir: Path
    parent_pid: int | None
    linger_s: float
    # Lockstep: the controller's tick, from taking a frame to handing over its commands.
    host_delay_s: float = 0.006
    # The world clock's start (ns); None: the machine's monotonic clock, as nxtform's.
    clock_start_ns: int | None = None
    # Start with the clock held: nothing moves until a controller takes it in lockstep.
    held: bool = False
    # Wiring mistakes built into robots, by name (`hw_mock.wiring`, `--wiring`).
    wiring: dict[str, RobotWiring] = field(default_factory=dict)
    # A floor seen by several cameras, each its own calibration, all on the one frame grid
    # (`nxtform.scenario.world_file_cameras`); empty: those of the run folder's cameras.json,
    # and without one the single camera of `camera`, as ever.
    cameras: tuple[WorldCamera, ...] = ()


@dataclass
class ExtraCamera:
    """A second (third, ...) camera of the floor: its drawing, its next frame begun, its ring."""

    name: str
    calibration: Path
    camera: SyntheticCamera
    prepper: FramePrepper
    bus: FrameBusWriter


class WorldProcess:
    """World + bricks + camera + control socket, all on daemon threads of this process."""

    def __init__(self, o: WorldOptions) -> None:
        # First: the start-up (drawing the floor, the lens map) is part of what a controller
        # waits for, and every thread started later inherits it; given back on `close` (a world
        # made inside a test's process leaves it as it was).
        self.priority_before = ThreadPriority.now()
        self.scheduling = raise_priority()
        self.o = o
        sc = o.scenario
        self.fleet = sc.fleet
        self.wiring = [o.wiring.get(r.name, RobotWiring()) for r in self.fleet.robots]
        bodies = [w.body(RobotBody(r.name, r.wheel_radius_m, r.track_m, r.radius_m, r.left_port,
                                   r.right_port, r.motor_direction))
                  for r, w in zip(self.fleet.robots, self.wiring, strict=True)]
        # A marker mounted turned: the camera draws it turned by this much (rad) on the robot.
        self.marker_yaw = np.array([w.marker_yaw_rad for w in self.wiring])
        cams = o.cameras or read_world_cameras(o.run_dir)
        self.camera_files = [c.calibration for c in cams] or [o.camera]
        calib = CameraCalibration.load(self.camera_files[0])
        arena = sc.arena
        self.camera = SyntheticCamera(calib, self.fleet, arena, seed=sc.seed)
        self.prepper = FramePrepper(self.camera)  # the next frame begun while the controller works
        self.timing = BtTiming()
        self.clock = WorldClock(o.clock_start_ns, held=o.held)
        t0_ns = self.clock.now_ns()
        self.world = World(bodies, sc.start_poses, WorldParams(motor=MotorModel()), sc.seed,
                           ns_to_s(t0_ns))
        self.world.set_obstacles(arena.circles_array(), arena.walls_array())
        self.farm = MockBrickFarm(self.world, self.timing, clock_ns=self.clock.now_ns)
        # The camera's frame grid (mid-exposure of frame k, ns) and the next frame to draw on
        # it; on held time frame k is published at frame_grid.at(k) + publish_lag_ns.
        self.frame_grid = Grid(t0_ns, period_ns(o.fps))
        self.exposure_ns = s_to_ns(o.exposure_s)
        self.publish_lag_ns = self.exposure_ns // 2 + RENDER_MODEL_NS
        self.next_frame = 1
        # True poses on a grid of their own, from the start.
        self.truth_grid = Grid(t0_ns, period_ns(TRUTH_HZ))
        self.next_truth = 0
        self.host_delay_s = o.host_delay_s
        w, h = calib.image_size
        self.bus = FrameBusWriter(w, h, 1, slots=4)
        self.camera_names = [c.name for c in cams]
        self.extra_cameras = [self._extra_camera(c) for c in cams[1:]]
        if self.extra_cameras:  # the one-camera world's frames stay exactly as they were
            self.publish_frame = self._publish_every_camera  # type: ignore[method-assign]
        self.camera_on = threading.Event()
        self.camera_on.set()
        # Markers covered (a robot lost by a mission event); the camera draws an occluder.
        self.hidden = np.zeros(len(self.fleet.robots), dtype=bool)
        self.frames_skipped = 0
        self.render_ms: deque[float] = deque(maxlen=300)
        self.publish_ms: deque[float] = deque(maxlen=300)  # capture time -> frame on the bus
        self._truth: deque[tuple[int, np.ndarray]] = deque(maxlen=int(TRUTH_HZ * TRUTH_KEEP_S))
        self._stop = threading.Event()
        self.control = ControlServer(self, self._stop)
        self.control_path = self.control.path
        self._threads: list[threading.Thread] = []

    def _extra_camera(self, c: WorldCamera) -> ExtraCamera:
        """Another camera over the same floor (the same seed: the same floor and clutter)."""
        calib = CameraCalibration.load(c.calibration)
        cam = SyntheticCamera(calib, self.fleet, self.o.scenario.arena, seed=self.o.scenario.seed)
        w, h = calib.image_size
        return ExtraCamera(c.name, c.calibration, cam, FramePrepper(cam),
                           FrameBusWriter(w, h, 1, slots=4))

    def camera_rings(self) -> list[CameraRing]:
        """Every camera's ring, the first one's being world.json's `shm`."""
        first = CameraRing(self.camera_names[0], self.bus.name, (self.bus.width, self.bus.height),
                           self.camera_files[0])
        return [first] + [CameraRing(c.name, c.bus.name, (c.bus.width, c.bus.height),
                                     c.calibration) for c in self.extra_cameras]

    def start(self) -> WorldProcess:
        if self.extra_cameras:  # before world.json: whoever finds that finds the rings too
            write_camera_rings(self.o.run_dir, self.camera_rings())
        self.farm.start()
        for server, w in zip(self.farm.servers, self.wiring, strict=True):
            if w.off:  # switched off before anyone connects: no device, no answer
                server.switch_off()
        for name, fn in (("physics", self._physics), ("camera", self._camera)):
            th = threading.Thread(target=fn, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        self.control.start()
        return self

    def info(self) -> WorldInfo:
        """world.json: where this world's devices are."""
        bricks = {}
        for r in self.fleet.robots:
            key = r.brick.address if r.brick.kind == "mock" else r.name
            bricks[key] = self.farm.path(r.name)
        tm = self.timing
        return WorldInfo(
            pid=os.getpid(), shm=self.bus.name, bricks=bricks, control=self.control_path,
            names=self.fleet.names(), fps=self.o.fps,
            image_size=(self.bus.width, self.bus.height), t_start_ns=self.frame_grid.t0_ns,
            command_latency_s=4 * tm.msg_cost_s + tm.latency_s,
        )

    def close(self) -> None:
        """Stop the threads, the bricks, the ring and the socket (bounded waits)."""
        self._stop.set()
        for th in self._threads:
            th.join(2.0)
        self.control.close()
        self.prepper.close()
        self.farm.close()
        self.bus.close()
        for c in self.extra_cameras:
            c.prepper.close()
            c.bus.close()
        if self.extra_cameras:
            (self.o.run_dir / RINGS_FILE).unlink(missing_ok=True)
        self.priority_before.restore()

    # -------------------------------------------------------------------- threads

    def _keeps_time(self) -> None:
        """The calling thread keeps real time: SCHED_RR when permitted; the bricks' threads (tty
        I/O) stay at nice -20. Not in a world started held: held time has no deadlines."""
        if not self.o.held:
            realtime_thread()

    def _physics(self) -> None:
        """Advance the world to now every couple of ms; sample the true poses on their grid.
        Idle while a controller holds the clock (its stepper does both)."""
        self._keeps_time()
        while not self._stop.wait(PHYSICS_PERIOD_S):
            if not self.clock.wait_free(HELD_WAIT_S):
                continue
            with self.clock.mutex:
                if self.clock.held:
                    continue
                now = self.clock.now_ns()
                self.advance_to_ns(now)
                if now >= self.truth_grid.at(self.next_truth):
                    self.sample_truth()

    # What the lockstep stepper moves (`hw_mock.lockstep.SteppedWorld`).

    @property
    def bricks(self) -> list[MockBrickServer]:
        return self.farm.servers

    @property
    def frames_published(self) -> int:
        return self.bus.frames

    def advance_to_ns(self, t_ns: int) -> None:
        self.world.advance_to(ns_to_s(t_ns))

    def act(self, event: dict[str, Any]) -> dict[str, Any]:
        return apply_world_event(self, event)

    def sample_truth(self) -> None:
        """Keep the true poses now (the world is at the clock's time); the next sample is the
        next point of the truth grid."""
        now = self.clock.now_ns()
        with self.world.lock:
            self._truth.append((now, self.world.pose.copy()))
        self.next_truth = self.truth_grid.first_after(now)

    def frame_time(self, k: int) -> float:
        """Mid-exposure time of frame k on the camera's grid (seconds)."""
        return ns_to_s(self.frame_grid.at(k))

    def _camera(self) -> None:
        """Frames on the grid t0 + k / fps: drawn after the exposure ends, stamped mid-exposure.
        Idle while a controller holds the clock (its stepper draws them)."""
        self._keeps_time()
        half = self.exposure_ns // 2
        grid = self.frame_grid
        self.next_frame = grid.first_after(self.clock.now_ns())
        while not self._stop.is_set():
            if self.clock.held:
                self.clock.wait_free(HELD_WAIT_S)
                continue
            k = self.next_frame
            delay_ns = grid.at(k) + half - self.clock.now_ns()
            if delay_ns > 0:  # short waits: a hold in between is noticed within 10 ms
                self._stop.wait(min(delay_ns / NS_PER_S, 0.01))
                continue
            with self.clock.mutex:
                if self.clock.held or self.next_frame != k:
                    continue
                self.advance_to_ns(self.clock.now_ns())
                self.publish_frame(k)
                nxt = k + 1
                newest = grid.first_after(self.clock.now_ns() - half) - 1
                if newest > nxt:  # fell behind: skip to the newest frame time, never burst
                    self.frames_skipped += newest - nxt
                    nxt = newest
                self.next_frame = nxt

    def publish_frame(self, k: int) -> None:
        """Draw frame k from the world's pose history and put it on the bus (camera on)."""
        if not self.camera_on.is_set():
            return
        t_k_ns = self.frame_grid.at(k)
        t_k = ns_to_s(t_k_ns)
        w0 = time.perf_counter()
        poses = self.world.pose_at(t_k)
        poses[:, 2] += self.marker_yaw
        v, w = self.world.velocities()
        img, _ = self.prepper.compose(k, t_k, poses, np.column_stack([v, w]),
                                      exposure_s=self.o.exposure_s, visible=~self.hidden)
        self.bus.write(img, t_k_ns, k)
        self.prepper.begin(k + 1, ns_to_s(self.frame_grid.at(k + 1)))
        self.render_ms.append((time.perf_counter() - w0) * 1e3)
        self.publish_ms.append((self.clock.now_ns() - t_k_ns) / 1e6)

    def _publish_every_camera(self, k: int) -> None:
        """Frame k of every camera (a floor seen by several): the first camera's as a one-camera
        world draws it, then each other's from the same poses at the same capture time."""
        WorldProcess.publish_frame(self, k)
        if not self.camera_on.is_set():
            return
        t_k_ns = self.frame_grid.at(k)
        t_k = ns_to_s(t_k_ns)
        poses = self.world.pose_at(t_k)
        poses[:, 2] += self.marker_yaw
        v, w = self.world.velocities()
        vel, t_next = np.column_stack([v, w]), ns_to_s(self.frame_grid.at(k + 1))
        for c in self.extra_cameras:
            img, _ = c.prepper.compose(k, t_k, poses, vel, exposure_s=self.o.exposure_s,
                                       visible=~self.hidden)
            c.bus.write(img, t_k_ns, k)
            c.prepper.begin(k + 1, t_next)

    def status(self) -> dict[str, Any]:
        """Motor states now (after bringing the world to now) and the bricks' last commands."""
        now_ns = self.clock.now_ns()
        w = self.world
        with self.clock.mutex:
            self.advance_to_ns(self.clock.now_ns())
        with w.lock:
            applied = w.power * w.enabled[:, None]
            power = applied.tolist()
            # driving: above the motor's own deadband, i.e. turning the wheel under power (a
            # motor powered below it stands still, and a tacho limit can never end it)
            driving = (np.abs(applied) > w.hidden.deadband_power).tolist()
            shaft = w.shaft_dps.tolist()
            t_world = w.t
        last: dict[str, dict[str, Any]] = {}
        for server, body in zip(self.farm.servers, w.bodies, strict=True):
            last[body.name] = _last_settings(server)
        rm, pm = list(self.render_ms), list(self.publish_ms)
        return {
            "t": ns_to_s(now_ns), "t_ns": now_ns, "t_world": t_world, "pid": os.getpid(),
            "names": [b.name for b in w.bodies],
            "power": power, "driving": driving, "shaft_dps": shaft, "last_set": last,
            "camera_on": self.camera_on.is_set(), "frames": self.bus.frames,
            "scheduling": self.scheduling, "lockstep": self.clock.held,
            "hidden": self.hidden.tolist(),
            # what motor calibration should find: the motors' drawn parameters, per robot
            # (left, right), the ground truth a lab never has
            "motor_params": {"gain_dps_per_power": w.hidden.gain_dps_per_power.tolist(),
                             "deadband_power": w.hidden.deadband_power.tolist(),
                             "lag_s": w.hidden.lag_s.tolist()},
            "frames_skipped": self.frames_skipped,
            "render_ms_p50": float(np.median(rm)) if rm else None,
            "publish_lag_ms_p50": float(np.median(pm)) if pm else None,
            "publish_lag_ms_p99": float(np.percentile(pm, 99)) if pm else None,
            "collisions_total": w.collisions, "obstacle_collisions_total": w.obstacle_collisions,
            **({"cameras": {r.name: r.shm for r in self.camera_rings()}}
               if self.extra_cameras else {}),
        }

    def pending(self) -> dict[str, int]:
        """Requests each brick has read on its current link and not yet answered: on held time a
        controller connecting its links moves time on only once each has its request in."""
        return {s.name: s.requests_pending for s in self.farm.servers}

    def truth(self, t_from_ns: int, t_to_ns: int, out: str | None) -> dict[str, Any]:
        """True poses sampled in [t_from_ns, t_to_ns], collisions and closest approach in that
        window, each robot's last pose in it; written to `out`/truth.csv (t in seconds) and
        `out`/world_summary.json when `out` is given."""
        samples = [(t, p) for t, p in list(self._truth) if t_from_ns <= t <= t_to_ns]
        radius = self.world.radius
        span_ns = samples[-1][0] - samples[0][0] if len(samples) > 1 else 0
        # The rate the samples came at (in real time a busy machine's physics thread skips
        # points of the grid; on held time the stepper takes every one) and the grid's own.
        achieved = (len(samples) - 1) / ns_to_s(span_ns) if span_ns > 0 else None
        summary: dict[str, Any] = {"samples": len(samples),
                                   "truth_hz": None if achieved is None else round(achieved, 2),
                                   "truth_grid_hz": TRUTH_HZ,
                                   "collisions_total": self.world.collisions,
                                   "obstacle_collisions_total": self.world.obstacle_collisions}
        summary.update(contact_summary([p for _, p in samples], radius))
        # Obstacles (one put down mid-run among them) are checked live, over the world's life.
        summary["obstacle_collisions"] = self.world.obstacle_collisions
        summary["min_obstacle_clearance_m"] = (
            None if not math.isfinite(self.world.min_obstacle_clearance)
            else self.world.min_obstacle_clearance)
        names = [b.name for b in self.world.bodies]
        if samples:  # where each robot is at the window's end (a robot the camera misses)
            summary["last_poses"] = dict(zip(names, samples[-1][1].tolist(), strict=True))
        if out is not None:
            d = Path(out)
            d.mkdir(parents=True, exist_ok=True)
            lines = ["t,robot,x,y,theta\n"]
            for t, p in samples:
                lines.extend(f"{ns_to_s(t):.6f},{n},{x:.6f},{y:.6f},{th:.6f}\n"
                             for n, (x, y, th) in zip(names, p, strict=True))
            (d / "truth.csv").write_text("".join(lines), encoding="utf-8")
            (d / "world_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary


def _last_settings(server: MockBrickServer) -> dict[str, Any]:
    """The last SETOUTPUTSTATE applied on each port (newest first, without copying the log)."""
    ports: dict[str, Any] = {}
    with server._lock:  # the server appends under this lock
        for a in reversed(server.applied):
            if a.opcode != SETOUTPUTSTATE or not 0 <= a.port < 3:
                continue
            name = PORTS[a.port]
            if name not in ports:
                ports[name] = {"power": a.power, "mode": a.telegram[4], "t_applied": a.t_applied}
            if len(ports) == 2:
                break
    return ports


