"""`nxtform fly` on the whole loop: camera -> tracker -> supervisor -> controller -> drive ->
links -> bricks, at a fixed rate, on hardware or against the simulated world of `hw_mock`.

The same code runs in both cases; only where the frames and the bricks are differs:
- hardware (`fly` without `--dry-run`): a camera device (`NXTFORM_CAMERA_INDEX`, default 0) and
  the bricks of the fleet file (Bluetooth, device file, USB);
- `--dry-run --sim full`: a world process (`python -m hw_mock`, started here and stopped at the
  end) whose camera writes a shared-memory frame ring and whose bricks sit on ptys; the fleet's
  `mock:<name>` bricks resolve to those ptys, reached through nxt-python's devfile backend;
- `NXTFORM_WORLD=<world.json>`: an already running world (started by hand, or by a test).

With `--fast` the dry run is on simulated time: this process holds the world's clock
(`nxtform.runtime.lockstep`), so the world moves only as the loop waits and a tick costs no
simulated time beyond a modelled computing delay. Camera, tracker, links and bricks are the
same; only the clock differs. Mission events that act on the world (lose, restore, an obstacle
put down) are sent to the world process: in lockstep with the advance, in real time by a thread.

The loop is phased to the camera: it starts just after a frame arrives, so each tick tracks a
fresh frame (end-to-end latency about 10 ms instead of up to a period more). Every exit path
brakes every robot: the end, Ctrl-C, SIGTERM, an exception, the camera silent for 0.5 s, a loop
that stops ticking (watchdog thread); a killed process is covered by the bricks' lease. The true
poses of a simulated world come from the world process after the run, for the summary only.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from nxtform.commands.fly import (
    _dry_fleet,
    _mission,
    _pct,
    _print_summary,
    _Progress,
    _warn_if_infeasible,
)
from nxtform.config import ConfigError, RobotConfig, load_fleet
from nxtform.control.formation import FormationSpec, min_slot_distance
from nxtform.control.tracking import make_controller
from nxtform.drive.diffdrive import DriveBases, MotorCalibration
from nxtform.drive.lease import LeaseModel
from nxtform.drive.nxt_link import Connector, LinkSet, NxtLink, default_connector, devfile_connector
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.flight import Flight, FlightParts
from nxtform.runtime.lockstep import (
    LockstepClock,
    LockstepError,
    LockstepFrames,
    world_clock_offset_ns,
)
from nxtform.runtime.loop import Clock, FixedRateLoop, RealClock
from nxtform.runtime.mission import check_robot_names
from nxtform.runtime.pipeline import (
    ENV_NO_PRIORITY,
    LinkSink,
    LoopWatchdog,
    TrackerPoseSource,
    raise_priority,
    realtime_thread,
)
from nxtform.runtime.report import RunRecorder, formation_summary, plot_trajectories, write_summary
from nxtform.runtime.supervisor import Supervisor
from nxtform.runtime.telemetry import TelemetryWriter, fill_true_poses
from nxtform.runtime.view import MjpegServer, VideoSink, ViewAnnotator, ViewFeeder
from nxtform.runtime.world_events import WorldEventForwarder
from nxtform.timebase import ns_to_s, s_to_ns
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import DeviceSettings, FrameSource, load_device_settings
from nxtform.vision.tracker import Tracker

ENV_WORLD = "NXTFORM_WORLD"
ENV_CAMERA_INDEX = "NXTFORM_CAMERA_INDEX"
# The brick-side lease: a robot whose host falls silent coasts after about this long. Shorter
# than the 0.5 s the safety case asks for, leaving room for the last command's age (up to a
# tick, plus 31 ms on the link) and for motors slower than the lease's nominal model: near the
# deadband a motor may cover the lease's degrees in 1.5 x its time (power 12 with a deadband of
# 9.5 instead of 8). The floor of the tacho limit is lowered from 10 to 4 degrees for the same
# reason. Measured on the mock after SIGKILL, robots turning at low power: every motor stopped
# 0.39-0.48 s after the kill with 0.3 s and a 10-degree floor, 0.30-0.35 s with these.
LEASE_S = 0.25
LEASE_MODEL = LeaseModel(min_deg=4)
CAMERA_SILENCE_S = 0.5
LOOP_STALL_S = 0.5
LOOP_STALL_LOCKSTEP_S = 5.0
LINKS_UP_TIMEOUT_S = 10.0
# Command hand-over -> motors, on hardware with the lease: 4 telegrams x 4 ms + 15 ms (bench_link).
DEFAULT_COMMAND_LATENCY_S = 0.032
# A tick waits at most this fraction of a period for a frame that is due (see _phase_to_camera).
FRAME_WAIT = 0.4
# OpenCV's thread pool on a 2-core machine shared with the camera costs more than it gives:
# measured here, a full-frame detection takes 5.8 ms on one thread and 8.0 ms on two (and
# 25-38 ms with the world process busy on the other core).
CV_THREADS = 1
# The live view and the video: at most this many frames a second.
VIEW_FPS = 15.0


class _RunEndedError(Exception):
    """A run that cannot go on, with the status line and exit code to end it with; `device`
    when the camera or a brick (in a dry run: the world process) is the cause."""

    def __init__(self, status: str, code: int = 1, device: bool = False) -> None:
        super().__init__(status)
        self.status, self.code, self.device = status, code, device


class _TerminatedError(Exception):
    """SIGTERM before the loop was running."""


def run_whole_loop(a: argparse.Namespace, formations: dict[str, FormationSpec]) -> int:
    mission = _mission(a, formations)
    arena, path = mission.arena, mission.path
    a.formation, a.robots, a.duration = mission.formation, mission.robots, mission.duration_s
    spec = formations[a.formation]
    fleet = _dry_fleet(a) if a.dry_run else load_fleet(a.fleet)
    check_robot_names(mission, fleet.names())
    names = fleet.names()
    n = len(names)
    slots = spec.slots_for(n)
    radius = np.array([r.radius_m for r in fleet.robots])
    clearance = 2 * float(radius.max())
    if n > 1 and min_slot_distance(slots) < clearance:
        raise ConfigError(
            f"formation {a.formation}: slots {min_slot_distance(slots):.2f} m apart, expected "
            f"at least {clearance:.2f} m (two robot radii from {fleet.source})")
    _warn_if_infeasible(path, slots, a.duration, a.formation, arena, float(radius.max()))
    world_events = [ev for ev in mission.events if ev.kind != "switch"]
    if world_events and not a.dry_run:
        print(f"nxtform fly: {len(world_events)} mission events that act on the world (lose, "
              "restore, add_obstacle) are for dry runs: on hardware the operator acts them out",
              file=sys.stderr)
    if a.fast and not a.dry_run:
        raise ConfigError("--fast: simulated time needs --dry-run (hardware runs in real time)")
    cv2.setNumThreads(CV_THREADS)
    motors, motors_from = _motor_calibration(a.motors, names)
    calib = CameraCalibration.load(a.camera)
    device = None if a.dry_run else camera_device(a.camera_device, calib, a.camera)
    scheduling = raise_priority()  # before any thread is started: they inherit it
    out: Path = a.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)

    world_proc: Any = None
    info: Any = None
    lockstep: LockstepClock | None = None
    state: dict[str, Any] = {"loop": None, "silent": False}

    def on_term(*_: object) -> None:
        if state["loop"] is None:
            raise _TerminatedError
        state["loop"].stop()

    previous = signal.signal(signal.SIGTERM, on_term)
    frames: FrameSource | None = None
    links: LinkSet | None = None
    flight: Flight | None = None
    source = sink = loop = watchdog = None
    view: ViewFeeder | None = None
    forwarder: WorldEventForwarder | None = None
    status, code, t_start = "failed before the loop started", 1, math.nan
    world_cause = False
    # First of all, so that a run that fails at start leaves its telemetry's header.
    telemetry = TelemetryWriter(out / "telemetry.csv", names)
    try:
        # The one clock of frames, commands and the lease: wall time on hardware, the world's
        # own time in a dry run (the same as wall time for a world that never was in lockstep).
        world_proc, info, offset = _connect_world(a, n, out)
        if a.fast and info is not None:
            lockstep = LockstepClock(info.control, offset_ns=offset)
        clock: Clock = lockstep if lockstep is not None else RealClock(offset)
        now = clock.now
        frames = _open_frames(info, device)
        links = LinkSet([NxtLink(r, connect=_connector(r, info), lease_s=LEASE_S,
                                 lease_model=LEASE_MODEL, clock_ns=clock.now_ns)
                         for r in fleet.robots]).start()
        fps = info.fps if info is not None else 30.0
        if lockstep is not None:
            lockstep.links = links
            frames = LockstepFrames(frames, lockstep)
        source = TrackerPoseSource(frames, Tracker(fleet, calib), 1.0 / a.rate,
                                   wait_s=FRAME_WAIT * min(1.0 / a.rate, 1.0 / fps), clock=now)
        sink = LinkSink(links, source, clock=now)
        _wait_links_up(links)
        loop_period_ns = None
        if lockstep is not None:
            lockstep.take()  # from here the world moves only when the loop waits
            t_start_ns, warm_ms = _phase_to_held_camera(source, lockstep)
            if a.rate == fps:  # one tick a frame: the loop's grid is the camera's, exactly
                loop_period_ns = int(lockstep.grid["frame_period_ns"])
        else:
            t_start_ns, warm_ms = _phase_to_camera(source, 1.0 / a.rate, now)
        t_start = ns_to_s(t_start_ns)
        controller = make_controller(a.controller)
        cmd_latency = info.command_latency_s if info is not None else DEFAULT_COMMAND_LATENCY_S
        if lockstep is not None and lockstep.modelled_delay_s is not None:
            # the tick's computing time is modelled, not measured
            sink.modelled_s = lockstep.modelled_delay_s
            warm_ms = 1e3 * sink.modelled_s - 1.0
        on_world_event = None
        if lockstep is not None:
            on_world_event = lockstep.post_event
        elif info is not None and world_events:
            from hw_mock.process import world_request

            world = info
            forwarder = WorldEventForwarder(
                lambda req: world_request(world, req, timeout_s=2.0))
            on_world_event = forwarder.post
        parts = FlightParts(
            supervisor=Supervisor(path, formations, a.formation, n, arena,
                                  mission.corridor_formation, float(radius.max())),
            controller=controller, bases=DriveBases.from_fleet(fleet), motors=motors,
            source=source, sink=sink,
            # from the tick's start to the motors: the tick's own work, then the link
            link_latency_s=cmd_latency + (warm_ms + 1.0) / 1e3, truth=None,
            avoidance=AvoidanceStage(radius, arena, getattr(controller, "k_theta", 3.0))
            if a.avoidance else None,
            events=mission.events if info is not None else tuple(
                ev for ev in mission.events if ev.kind == "switch"),
            on_world_event=on_world_event,
        )
        recorder = RunRecorder(names)
        flight = Flight(parts, names, t_start, telemetry, recorder)
        _warm_controller(parts, source, t_start)
        view = _open_view(a, calib, fleet, held_time=lockstep is not None)
        loop = FixedRateLoop(a.rate, clock, period_ns=loop_period_ns)
        # On held time a stalled loop stalls the world with it: only a wedged process matters.
        watchdog = LoopWatchdog(links, loop.stop,
                                LOOP_STALL_S if lockstep is None else LOOP_STALL_LOCKSTEP_S)
        fl, src, snk, wd = flight, source, sink, watchdog

        def tick(t: float) -> bool:
            # A frame waiting in the ring means this process was late, not the camera silent.
            if src.silent_for(t) > CAMERA_SILENCE_S and not src.catch_up():
                state["silent"] = True
                snk.stop_all()
                return False
            keep = fl.tick(t)
            wd.beat()
            if view is not None and src.last_image is not None and src.last is not None:
                rel = t - fl.t0
                tgt = parts.supervisor.target(rel)
                view.offer(src.last_image, fl.last_seen, src.last.seen,
                           parts.supervisor.references(rel)[:, :2], (tgt.x, tgt.y),
                           fl.last_error, rel, parts.supervisor.current)
            return keep

        state["loop"] = loop
        clock.sleep_until_ns(t_start_ns)
        with watchdog, _Progress(flight, clock, a.duration, a.quiet):
            rt = realtime_thread()  # the loop thread only, once the others are started
            scheduling = f"{scheduling}, loop {rt}" if rt else scheduling
            if not rt and lockstep is None and not os.environ.get(ENV_NO_PRIORITY):
                print("nxtform fly: real-time scheduling not granted to the loop (it needs root, "
                      "CAP_SYS_NICE or an rtprio limit, see README): on a busy machine expect "
                      "deadline misses", file=sys.stderr)
            loop.run(tick, a.duration)
        if state["silent"]:
            status = f"stopped: the camera gave no frame for {CAMERA_SILENCE_S:g} s"
        elif watchdog.fired:
            status = f"stopped: the loop did not tick for {watchdog.stall_s:g} s"
        elif loop.stop_requested:
            status, code = "stopped by SIGTERM", 0
        else:
            status, code = "completed", 0
    except _RunEndedError as end:
        status, code, world_cause = end.status, end.code, end.device
    except _TerminatedError:
        status, code = "stopped by SIGTERM", 0
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except LockstepError as exc:  # the world process did not answer or refused: its cause
        status, world_cause = f"failed: {exc}", True
    except BaseException as exc:
        status = f"failed: {type(exc).__name__}: {exc}"
        raise
    finally:
        if links is not None:
            links.stop_all()  # first of all: every motor braked
        if lockstep is not None:
            try:
                lockstep.release()  # the brakes land, and the world runs free again
            except Exception as exc:
                print(f"nxtform fly: handing the world's clock back: {exc}", file=sys.stderr)
        if forwarder is not None:
            forwarder.close(3.0)
        signal.signal(signal.SIGTERM, previous)
        if links is not None:
            links.close_all()
        if view is not None:
            view.close()
        if frames is not None:
            frames.close()
        if telemetry is not None:
            telemetry.close()
        summary = _summary(a, status, n, flight, loop, source, sink, links, telemetry, watchdog,
                           motors_from, info, out, t_start)
        summary["mission"] = mission.name
        if flight is not None:
            summary.update(flight.behaviour_summary([ev.at_s for ev in mission.events]))
        summary["scheduling"] = scheduling
        if lockstep is not None:
            summary["lockstep"] = lockstep.stats()
        if forwarder is not None:
            summary["world_events"] = forwarder.stats()
        write_summary(out / "summary.json", summary)
        if world_proc is not None:
            from hw_mock.process import stop_world

            stop_world(world_proc)
    _print_summary(summary, out)
    if code and status not in ("completed",):
        # (a world that did not start at all said so in the status, with its log's end)
        tail = _world_log_tail(out) if world_cause and world_proc is not None else ""
        print(f"nxtform fly: {status}{tail}", file=sys.stderr)
    return code


def _world_log_tail(out: Path, lines: int = 5) -> str:
    """The last lines of the world process's log, for a message whose cause is the world."""
    log = out / "world.log"
    try:
        text = log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return f"; the end of {log}: " + " | ".join(text[-lines:]) if text else ""


# ------------------------------------------------------------------------------ set-up


def _open_view(a: argparse.Namespace, calib: CameraCalibration, fleet: Any,
               held_time: bool = False) -> ViewFeeder | None:
    """The live view (`--view PORT`: MJPEG on 127.0.0.1, `--video FILE`), or None; on held
    time one every n ticks (n the loop's rate over VIEW_FPS), so a video plays at true speed."""
    if a.view is None and a.video is None:
        return None
    heights = np.array([r.marker_height_m for r in fleet.robots])
    annotator = ViewAnnotator(calib, fleet.names(), heights)
    every = max(1, round(a.rate / VIEW_FPS)) if held_time else 0
    fps = a.rate / every if held_time else VIEW_FPS
    server = MjpegServer(port=a.view).start() if a.view is not None else None
    video = VideoSink(a.video, fps, tuple(calib.image_size)) if a.video is not None else None
    if server is not None:
        print(f"nxtform fly: live view at {server.url}", file=sys.stderr)
    return ViewFeeder(annotator, server, video, max_fps=VIEW_FPS, held_every=every).start()


def _motor_calibration(path: Path, names: list[str]) -> tuple[MotorCalibration, str]:
    if path.exists():
        return MotorCalibration.load(path, names), str(path)
    print(f"nxtform fly: {path} not found: using nominal motor calibration (gain 11 deg/s per "
          "power, deadband 8); run `nxtform calibrate motors` for better tracking",
          file=sys.stderr)
    return MotorCalibration.nominal(len(names)), "nominal"


def _world_args(a: argparse.Namespace, n: int) -> list[str]:
    """The world process's options for this mission (absolute paths: it may run elsewhere)."""
    p = a.path if not Path(a.path).exists() else str(Path(a.path).resolve())
    args = ["--fleet", str(a.fleet.resolve()), "--robots", str(n), "--seed", str(a.seed),
            "--camera", str(a.camera.resolve()), "--arena", str(a.arena.resolve()),
            "--formations", str(a.formations.resolve()), "--formation", a.formation,
            "--path", p]
    if a.mission is not None:  # its arena (posts, walls) and path place and surround the robots
        args += ["--mission", str(Path(a.mission).resolve())]
    return args


def _connect_world(a: argparse.Namespace, n: int, out: Path) -> tuple[Any, Any, int]:
    """(world process or None, WorldInfo or None, the world's clock minus this machine's
    monotonic clock in ns): the running world `NXTFORM_WORLD` names, a world process started
    for this dry run (its log in out/world.log), or none on hardware (offset 0)."""
    from_env = os.environ.get(ENV_WORLD)
    if not from_env and not a.dry_run:
        return None, None, 0
    from hw_mock.process import WorldInfo, spawn_world, stop_world

    if from_env:
        try:
            info = WorldInfo.load(from_env)
            return None, info, world_clock_offset_ns(info.control)
        except (OSError, ValueError, TypeError, KeyError, LockstepError) as exc:
            raise ConfigError(f"{ENV_WORLD}={from_env}: expected the world.json of a running "
                              f"world (python -m hw_mock prints it): {exc}") from None
    try:
        proc, info = spawn_world(_world_args(a, n), out)
    except RuntimeError as exc:  # its message ends with the world's last log lines
        raise _RunEndedError(f"failed: {exc}", device=True) from None
    try:
        return proc, info, world_clock_offset_ns(info.control)
    except (OSError, LockstepError) as exc:
        stop_world(proc)
        raise _RunEndedError(f"failed: the world's control socket: {exc}{_world_log_tail(out)}",
                             device=True) from None


def _open_frames(info: Any, device: DeviceSettings | None) -> FrameSource:
    if info is not None:
        from nxtform.vision.frame_bus import FrameBusReader

        return FrameBusReader(info.shm)
    from nxtform.vision.camera import DeviceSource

    return DeviceSource(device or DeviceSettings())


def camera_device(path: Path, calib: CameraCalibration, calib_from: Path) -> DeviceSettings:
    """The camera device's settings (`--camera-device`, defaults when the file is missing;
    `NXTFORM_CAMERA_INDEX` overrides the index), checked against the calibration's image size:
    poses from a camera calibrated at another size would be wrong everywhere."""
    settings = load_device_settings(path) if path.exists() else DeviceSettings()
    index = os.environ.get(ENV_CAMERA_INDEX)
    if index is not None:
        if not index.isdigit():
            raise ConfigError(f"{ENV_CAMERA_INDEX}: expected a device index (0, 1, ...), "
                              f"got {index!r}")
        settings = dataclasses.replace(settings, index=int(index))
    w, h = calib.image_size
    if (settings.width, settings.height) != (w, h):
        raise ConfigError(
            f"{path}: width, height: expected the size {calib_from} was calibrated at, {w}x{h}, "
            f"got {settings.width}x{settings.height} (calibrate again at that size, or set it)")
    return settings


def _connector(robot: RobotConfig, info: Any) -> Connector:
    """mock:<name> bricks resolve to the running world's ptys; others as the fleet file says."""
    if robot.brick.kind != "mock" or info is None:
        return default_connector(robot)
    path = info.bricks.get(robot.brick.address)
    if path is None:
        raise ConfigError(f"robot {robot.name}: the running world has no brick "
                          f"mock:{robot.brick.address} (it has {', '.join(info.bricks)})")
    return devfile_connector(path)


def _wait_links_up(links: LinkSet) -> None:
    t_end = time.monotonic() + LINKS_UP_TIMEOUT_S
    while time.monotonic() < t_end:
        if links.up_mask().all():
            return
        time.sleep(0.02)
    down = [f"{link.name} ({link.last_error or link.state})" for link in links if not link.up]
    raise _RunEndedError(f"failed: bricks not reachable within {LINKS_UP_TIMEOUT_S:g} s: "
                         + ", ".join(down), device=True)


def _phase_to_camera(source: TrackerPoseSource, period: float,
                     now: Callable[[], float] = time.monotonic) -> tuple[int, float]:
    """Track a few frames (warming the tracker), measure when frames arrive after their capture
    time, and pick the loop's start just before the next arrival. Returns (start ns, track
    ms)."""
    lags, caps = _warm_tracker(source, now)
    cam_period = float(np.median(np.diff(caps))) if len(caps) > 1 else period
    source.camera_period_s = cam_period
    source.arrival_lag_s = float(np.percentile(lags, 25))
    # A little before the usual arrival: the tick's read then takes the frame the moment it is
    # there (its wait is bounded), rather than the frame waiting for the tick.
    start = caps[-1] + float(np.percentile(lags, 25)) - 0.001
    while start < now() + 0.05:
        start += cam_period
    return s_to_ns(start), float(np.median(source.track_ms[-8:]))


def _phase_to_held_camera(source: TrackerPoseSource, clock: LockstepClock) -> tuple[int, float]:
    """On held time: warm the tracker as `_phase_to_camera` does, and start the loop exactly
    at the next frame's publication, the time the world itself publishes it at (ns), so that
    the loop's own wait (one advance) brings each frame. Returns (start ns, track ms)."""
    _warm_tracker(source, clock.now)
    grid = clock.grid
    source.camera_period_s = ns_to_s(int(grid["frame_period_ns"]))
    source.arrival_lag_s = ns_to_s(int(grid["publish_lag_ns"]))
    return clock.next_publication_ns, float(np.median(source.track_ms[-8:]))


def _warm_tracker(source: TrackerPoseSource, now: Callable[[], float]
                  ) -> tuple[list[float], list[float]]:
    """Track a first frame and 8 more (the tracker's first search is of the whole frame);
    returns each frame's arrival lag after its capture, and its capture time."""
    if source.prime(5.0) is None:
        raise _RunEndedError("failed: the camera gave no frame within 5 s", device=True)
    lags, caps = [], []
    for _ in range(8):
        frame = source.frames.read(1.0)
        if frame is None:
            raise _RunEndedError("failed: the camera stopped giving frames while starting",
                                 device=True)
        lags.append(now() - frame.t_capture)
        caps.append(frame.t_capture)
        source._use(frame)
    seen = source.last.seen if source.last is not None else np.zeros(0, bool)
    if not np.all(seen):
        missing = [r.name for r, s in zip(source.tracker.fleet.robots, seen, strict=True)
                   if not s]
        print(f"nxtform fly: not in view of the camera: {', '.join(missing)} (they stay stopped "
              "until seen)", file=sys.stderr)
    return lags, caps


def _warm_controller(parts: FlightParts, source: TrackerPoseSource, t0: float) -> None:
    """One throw-away control computation, so the first tick pays no first-call costs."""
    if source.last is not None:
        parts.controller.compute(source.last.poses.copy(), parts.supervisor.references(0.0))


# ------------------------------------------------------------------------------ summary


def _summary(a: argparse.Namespace, status: str, n: int, flight: Flight | None, loop: Any,
             source: TrackerPoseSource | None, sink: LinkSink | None, links: LinkSet | None,
             telemetry: TelemetryWriter | None, watchdog: LoopWatchdog | None,
             motors_from: str, info: Any, out: Path, t_start: float) -> dict[str, Any]:
    s: dict[str, Any] = {
        "status": status, "formation": a.formation, "controller": a.controller,
        "path": a.path, "robots": n, "seed": a.seed, "mode": "fast" if a.fast else "realtime",
        "sim": "full" if info is not None else "hardware", "duration_s": a.duration,
        "motors": motors_from, "lease_s": LEASE_S,
        "world_pid": getattr(info, "pid", None), "world_shm": getattr(info, "shm", None),
        "formation_rms_m": None, "formation_max_m": None, "settle_time_s": None,
        "collisions": None, "min_pair_distance_m": None, "deadline_misses": None,
    }
    rec = flight.recorder if flight is not None else None
    metric_rec, world = rec, None
    if info is not None and rec is not None and rec.t:
        try:
            metric_rec, world = _truth_recorder(rec, info, out, t_start)
        except Exception as exc:  # the figures are a convenience; never lose the summary for it
            print(f"nxtform fly: no ground truth from the world: {exc}", file=sys.stderr)
    if metric_rec is not None and metric_rec.t:
        s.update(formation_summary(metric_rec))
        s["metrics_from"] = "world truth" if world is not None else "tracker estimates"
    if world is not None:
        s["robot_collisions"] = world.get("collisions")
        s["obstacle_collisions"] = world.get("obstacle_collisions")
        s["collisions"] = (None if world.get("collisions") is None
                           else world["collisions"] + world.get("obstacle_collisions", 0))
        s["min_pair_distance_m"] = world.get("min_pair_distance_m")
        s["min_obstacle_clearance_m"] = world.get("min_obstacle_clearance_m")
        s["world"] = world
    if loop is not None:
        s.update(loop.stats.summary(skip_first=min(30, loop.stats.ticks // 10)))
        s["skipped_slots"] = loop.stats.skipped_slots
        s.update(_miss_figures(loop.stats))
    if sink is not None:
        s["latency_p50_ms"] = _pct(sink.latency_s, 50)
        s["latency_p99_ms"] = _pct(sink.latency_s, 99)
    if flight is not None:
        s["link_latency_s"] = flight.p.link_latency_s
        s["frame_age_at_tick_p50_ms"] = _pct(flight.recorder.latency_s, 50) if rec else None
    if source is not None:
        s["camera"] = {
            "frames_used": source.frames_used, "stale_ticks": source.stale_reads,
            "unseen_robot_ticks": source.unseen_robot_ticks,
            "track_p50_ms": float(np.median(source.track_ms)) if source.track_ms else None,
            "track_p99_ms": (float(np.percentile(source.track_ms, 99))
                             if source.track_ms else None),
            "torn_frames": getattr(source.frames, "torn", None),
        }
    if watchdog is not None:
        s["watchdog_fired"] = watchdog.fired
    if links is not None:
        s["links"] = links.stats()
    if telemetry is not None:
        s["telemetry_rows"] = telemetry.rows_written
        s["telemetry_dropped"] = telemetry.dropped
    if metric_rec is not None and metric_rec.t:
        try:
            plot_trajectories(metric_rec, out / "trajectories.png",
                              f"{a.formation}, {n} robots, {a.path}, {a.controller}, whole loop")
        except Exception as exc:
            print(f"nxtform fly: could not draw trajectories.png: {exc}", file=sys.stderr)
    return s


STARTUP_TICKS = 30


def _miss_figures(st: Any) -> dict[str, Any]:
    """Deadline misses after the first second (a tick misses when its start's lateness plus
    its duration runs past the next deadline), and the slowest ticks with their index."""
    d = np.asarray(st.durations_s)
    late = np.asarray(st.lateness_s[: len(d)])
    over = late + d > st.period_s
    slow = np.argsort(d)[::-1][:5]
    return {
        "deadline_misses_after_startup": int(over[STARTUP_TICKS:].sum()),
        "slowest_ticks_ms": {int(k): round(float(d[k]) * 1e3, 2) for k in slow},
    }


def _truth_recorder(rec: RunRecorder, info: Any, out: Path, t_start: float
                    ) -> tuple[RunRecorder, dict[str, Any]]:
    """The run's recorder with the world's true poses (interpolated to the tick times) in place
    of the tracker's, and the world's own figures for the run's time window."""
    from hw_mock.process import world_request

    t_abs = t_start + np.asarray(rec.t)
    world = world_request(info, {"cmd": "truth", "t_from_ns": s_to_ns(float(t_abs[0]) - 0.05),
                                 "t_to_ns": s_to_ns(float(t_abs[-1]) + 0.05),
                                 "out": str(out.resolve())},
                          timeout_s=10.0)
    ts, poses = read_truth(out / "truth.csv", rec.names)
    truth = interpolate_poses(ts, poses, t_abs)
    if (out / "telemetry.csv").exists():  # the true-pose columns, known only now
        fill_true_poses(out / "telemetry.csv",
                        lambda t: interpolate_poses(ts, poses, t_start + t), rec.names)
    out_rec = RunRecorder(rec.names)
    out_rec.t = list(rec.t)
    out_rec.poses = list(truth)
    out_rec.slots, out_rec.target = rec.slots, rec.target
    out_rec.active, out_rec.saturation = rec.active, rec.saturation
    out_rec.latency_s = rec.latency_s
    return out_rec, world


def read_truth(path: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """truth.csv (t, robot, x, y, theta) -> times (T,) and poses (T, N, 3) in `names` order."""
    index = {name: i for i, name in enumerate(names)}
    rows: dict[float, np.ndarray] = {}
    for line in path.read_text(encoding="utf-8").splitlines()[1:]:
        t, robot, x, y, th = line.split(",")
        if robot in index:
            row = rows.setdefault(float(t), np.full((len(names), 3), np.nan))
            row[index[robot]] = (float(x), float(y), float(th))
    ts = np.array(sorted(rows))
    if len(ts) < 2:
        raise ValueError(f"{path}: fewer than 2 samples")
    return ts, np.stack([rows[t] for t in ts])


def interpolate_poses(ts: np.ndarray, poses: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Poses (len(q), N, 3) at times q, linear in x, y and in the unwrapped heading."""
    out = np.empty((len(q), poses.shape[1], 3))
    for i in range(poses.shape[1]):
        out[:, i, 0] = np.interp(q, ts, poses[:, i, 0])
        out[:, i, 1] = np.interp(q, ts, poses[:, i, 1])
        th = np.interp(q, ts, np.unwrap(poses[:, i, 2]))
        out[:, i, 2] = (th + np.pi) % (2 * np.pi) - np.pi
    return out


__all__ = ["interpolate_poses", "read_truth", "run_whole_loop"]
