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
(`nxtform.simlink.lockstep`), so the world moves only as the loop waits and a tick costs no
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
import os
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from nxtform.clocks import Clock, RealClock
from nxtform.control.tracking import make_controller
from nxtform.drive.diffdrive import DriveBases
from nxtform.drive.lease import LeaseModel
from nxtform.drive.nxt_link import LinkSet, NxtLink
from nxtform.rt import ENV_NO_PRIORITY, ThreadPriority, raise_priority, realtime_thread
from nxtform.runtime import devices
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.flight import Flight, FlightParts
from nxtform.runtime.lifecycle import RunEndedError, run
from nxtform.runtime.loop import FixedRateLoop
from nxtform.runtime.mcap_log import McapRunLog, open_run_log, run_meta
from nxtform.runtime.mcap_scene import arena_scene, obstacle_scenes, path_points
from nxtform.runtime.pipeline import LinkSink, LoopWatchdog, TrackerPoseSource
from nxtform.runtime.preload import preload_for_run
from nxtform.runtime.progress import Progress
from nxtform.runtime.report import (
    RunRecorder,
    draw_trajectories,
    flight_events,
    formation_summary,
    percentile_ms,
)
from nxtform.runtime.run_inputs import VIEW_FPS, RunInputs, open_inputs, view_every
from nxtform.runtime.supervisor import Supervisor
from nxtform.runtime.telemetry import TelemetryWriter
from nxtform.runtime.truth import truth_recorder
from nxtform.runtime.view import ViewAnnotator, ViewFeeder
from nxtform.runtime.view_map import scenario_scene
from nxtform.scenario.scenario import Scenario
from nxtform.scenario.wire import WORLD_FILE
from nxtform.simlink.client import WorldLinkError
from nxtform.simlink.events import WorldEventForwarder
from nxtform.simlink.lockstep import LockstepClock, LockstepFrames
from nxtform.simlink.world import ENV_WORLD, WorldLaunch, stop_world, world_request
from nxtform.timebase import ns_to_s
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import FrameSource
from nxtform.vision.tracker import Tracker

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
# A tick waits at most this fraction of a period for a frame that is due
# (see TrackerPoseSource.phase_to_camera).
FRAME_WAIT = 0.4
# OpenCV's thread pool on a 2-core machine shared with the camera costs more than it gives:
# measured here, a full-frame detection takes 5.8 ms on one thread and 8.0 ms on two (and
# 25-38 ms with the world process busy on the other core).
CV_THREADS = 1
# Flying on camera agents (`--hosts` with cameras, `fly --dry-run --agents N --cameras N`): the
# flight starts at least this long after their first poses (phased to them), and a tick's work
# before its commands is a read of the fused poses (no tracking on this process): about this
# many ms.
FUSED_START_NS = 50_000_000
FUSED_TICK_MS = 1.0
# On held time, how long (wall time) the world waits after an advance for every camera agent
# alive to report the newest frame (a camera agent tracks one in 2-12 ms; a loaded machine can
# keep it off the CPU far longer). One that does not is counted, and time moves on.
HELD_CAMERA_WAIT_S = 5.0


def run_whole_loop(a: argparse.Namespace, sc: Scenario, launch: WorldLaunch | None = None,
                   inputs: RunInputs | None = None) -> int:
    """Fly `sc` on the whole loop (hardware, or a dry run against a world process: `launch`ed
    already, or started here); returns the exit code. `a` holds the run's options (rate, fast,
    out, view, ...), not what is flown; `inputs` the files and the view, opened already (read
    here if not). A launched world is stopped and the inputs closed on every way out."""
    try:
        inputs = inputs or open_inputs(a, sc.names)
        session = WholeLoop(a, sc, launch, inputs)
    except BaseException:
        if inputs is not None:
            inputs.close()
        if launch is not None:
            launch.stop()
        raise
    return run(session)


# The flight's set-up (the tracker's first frames) starts this long after the clock was taken,
# or once the links are up if that is later (connecting takes about 0.4 s of held time).
HELD_SETUP_NS = 1_000_000_000


class WholeLoop:
    """One whole-loop flight as a `nxtform.runtime.lifecycle.Session`."""

    device_errors = (WorldLinkError,)  # the world process did not answer or refused

    def __init__(self, a: argparse.Namespace, sc: Scenario, launch: WorldLaunch | None,
                 inputs: RunInputs) -> None:
        self.a, self.sc, self.inputs = a, sc, inputs
        self.launch = launch  # a world process already starting (`simlink.world.launch_world`)
        if sc.world_events() and not a.dry_run:
            print(f"nxtform fly: {len(sc.world_events())} mission events that act on the world "
                  "(lose, restore, add_obstacle) are for dry runs: on hardware the operator acts "
                  "them out", file=sys.stderr)
        cv2.setNumThreads(CV_THREADS)
        self.motors, self.motors_from = inputs.motors, inputs.motors_from
        self.calib, self.device = inputs.calib, inputs.device
        self.priority_before = ThreadPriority.now()  # given back as the run ends (`end`)
        self.scheduling = raise_priority()  # before any thread is started: they inherit it
        self.out: Path = a.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
        self.out.mkdir(parents=True, exist_ok=True)
        # First of all, so that a run that fails at start leaves its telemetry's header.
        self.telemetry = TelemetryWriter(self.out / "telemetry.csv", sc.names)
        self.mcap: McapRunLog | None = open_run_log(a, self.out, sc.names,
                                                    live=inputs.take_live())
        self.world_proc: Any = None
        self.info: Any = None
        self.lockstep: LockstepClock | None = None
        self.clock: Clock = RealClock()
        self.frames: FrameSource | None = None
        self.links: LinkSet | None = None
        self.source: TrackerPoseSource | None = None
        self.sink: LinkSink | None = None
        self.flight: Flight | None = None
        self.loop: FixedRateLoop | None = None
        self.watchdog: LoopWatchdog | None = None
        self.view: ViewFeeder | None = None
        self.forwarder: WorldEventForwarder | None = None
        self.agents: Any = None  # a dry run's brick agents (`fly --agents N`)
        self.t_start_ns, self.t_start = 0, float("nan")
        self.fps = 30.0  # the camera's, once it is open (a world says; hardware: the device's)
        self.silent = False
        self.fused = False  # the pose source is camera agents' (FusedPoseSource)

    # ------------------------------------------------------------------------ start

    def start(self) -> None:
        """The world (or hardware), the one clock, the devices; then the flight on them."""
        warm_ms = self._open_devices()
        self._build_flight(warm_ms)

    def _open_devices(self) -> float:
        """Camera, links and clock, phased to the camera; returns the tracker's ms a frame."""
        a, sc = self.a, self.sc
        preload_for_run()  # while the world starts and the links connect
        # The one clock of frames, commands and the lease: wall time on hardware, the world's
        # own time in a dry run (the same as wall time for a world that never was in lockstep).
        self.world_proc, self.info, offset = devices.connect_world(a, sc, self.out,
                                                                   self.launch)
        info = self.info
        if a.fast and info is not None:
            self.lockstep = LockstepClock(info.control, offset_ns=offset)
        self.clock = self.lockstep if self.lockstep is not None else RealClock(offset)
        now = self.clock.now
        hosts = self._hosts()
        self.fused = hosts is not None and bool(hosts.cameras)  # camera agents' poses
        if not self.fused:  # else the camera agents have the cameras
            self.frames = devices.open_frames(info, self.device)
        ls = self.lockstep
        t_taken = 0
        if ls is not None:  # from here the world moves only when this process waits: the
            t_taken = ls.take()  # links connect on held time, their round trips cost no wall time
        self.links = devices.open_links(
            sc, lambda r: NxtLink(r, connect=devices.brick_connector(r, info), lease_s=LEASE_S,
                                  lease_model=LEASE_MODEL, clock_ns=self.clock.now_ns), hosts,
            clock_ns=self.clock.now_ns)
        self.fps = info.fps if info is not None else 30.0
        if ls is not None and self.frames is not None:
            self.frames = LockstepFrames(self.frames, ls)
        if ls is not None and hosts is None:
            ls.links = self.links
            self.links.pace_by_commands(True)
        if self.fused:  # subscribed before the camera agents start
            self.source = self._fused_source(hosts)
        self.links.start()
        if self.agents is not None:  # after the controller's session listens: they connect
            self.agents.start(self.out / WORLD_FILE if self.launch is not None
                              or self.world_proc is not None
                              else Path(os.environ[ENV_WORLD]))
        if ls is not None and hosts is not None:  # agents' links connect on held time too,
            ls.links = self.links  # once every agent is there to be told it has begun
            self.links.pace_by_commands(True)  # (`nxtform.agents.held`)
        if ls is not None and self.fused:  # camera agents track every frame held time shows
            self._follow_cameras(ls)
        if not self.fused:
            self.source = TrackerPoseSource(
                self.frames, Tracker(sc.fleet, self.calib), 1.0 / a.rate,
                wait_s=FRAME_WAIT * min(1.0 / a.rate, 1.0 / self.fps), clock=now)
        self.sink = LinkSink(self.links, self.source, clock=now)
        devices.wait_links_up(self.links, None if ls is None else ls.connect_step,
                              devices.LINKS_UP_TIMEOUT_S if hosts is None
                              else devices.AGENT_LINKS_UP_TIMEOUT_S)
        if self.fused and ls is None:
            self.t_start_ns, warm_ms = self._wait_cameras()
        elif ls is None:
            self.t_start_ns, warm_ms = self.source.phase_to_camera(1.0 / a.rate, now)
        else:
            # The flight's set-up starts at the same held time whenever the links came up, with
            # their heartbeats timed from there: a --fast run is the same from run to run.
            ls.sleep_until_ns(t_taken + HELD_SETUP_NS)
            self.links.restart_schedule(ls.now_ns())
            ls.flight_starts()  # the connecting advances counted apart
            if self.fused:
                self.t_start_ns, warm_ms = self._held_cameras_ready(ls)
            else:
                self.t_start_ns, warm_ms = self.source.phase_to_publication(
                    now, lambda: ls.next_publication_ns, int(ls.grid["frame_period_ns"]),
                    int(ls.grid["publish_lag_ns"]))
            if ls.modelled_delay_s is not None:  # the tick's computing time is modelled
                self.sink.modelled_s = ls.modelled_delay_s
                warm_ms = 1e3 * ls.modelled_delay_s - 1.0
        self.t_start = ns_to_s(self.t_start_ns)
        return warm_ms

    def _hosts(self) -> Any:
        """Which robots brick agents hold (nxtform.agents): none (the default), those of
        `--hosts FILE` (read by fly before the world started), or a dry run's `--agents N`,
        whose files are written into the run's folder here and processes started later (with
        a camera agent for each camera of a world that has several: `fly --cameras N`)."""
        n = getattr(self.a, "agents", None)
        if n:
            from nxtform.agents.launch import DryRunAgents

            self.agents = DryRunAgents.prepare(self.out, self.sc.fleet, n,
                                               cameras=self._world_cameras())
            return self.agents.hosts
        return getattr(self.a, "hosts_config", None)

    def _world_cameras(self) -> dict[str, Path]:
        """A running world's cameras (name -> calibration) when it has several, as it says in
        its run folder's camera_rings.json (written before world.json); {} for one camera."""
        from nxtform.scenario.world_file_cameras import RINGS_FILE, read_camera_rings

        if self.launch is not None or self.world_proc is not None:
            folder = self.out
        else:
            folder = Path(os.environ[ENV_WORLD]).parent
        if self.info is None or not (folder / RINGS_FILE).exists():
            return {}
        return {r.name: r.calibration for r in read_camera_rings(folder / RINGS_FILE).values()}

    def _fused_source(self, hosts: Any) -> Any:
        """The camera agents' poses fused (`runtime.fused_source`), on the Zenoh session of the
        agents' links (one session listens on the hosts file's endpoint), left open for them."""
        from nxtform.agents.remote import AgentLinks
        from nxtform.runtime.fused_source import FusedPoseSource

        session = next(p.session for p in self.links.parts if isinstance(p, AgentLinks))
        return FusedPoseSource(hosts.net, list(hosts.cameras), self.sc.names, session,
                               clock_ns=self.clock.now_ns, close_session=False).start()

    def _wait_cameras(self) -> tuple[int, float]:
        """Every camera agent's first frame (bounded), and a word on robots none of them sees;
        the flight starts just before the cameras' next round of poses is due.
        Returns (start ns, the tick's own ms before the commands: a read, no tracking)."""
        src = self.source
        if not src.wait_first(devices.AGENT_LINKS_UP_TIMEOUT_S):
            silent = [c for c in src.cameras if src.last_frame[c] < 0]
            raise RunEndedError(f"failed: no poses from camera agent {', '.join(silent)} within "
                                f"{devices.AGENT_LINKS_UP_TIMEOUT_S:g} s", device=True)
        missing = src.wait_all_seen(2.0)
        if missing:
            print(f"nxtform fly: not in view of any camera: {', '.join(missing)} (they stay "
                  "stopped until seen)", file=sys.stderr)
        # Phased to the cameras as the one-camera loop is to its camera (a tick then takes a
        # fresh capture of each: `FusedPoseSource.phase_to_cameras`).
        wait_s = FRAME_WAIT * min(1.0 / self.a.rate, 1.0 / self.fps)
        return (src.phase_to_cameras(FUSED_START_NS, wait_s),
                FUSED_TICK_MS)

    def _follow_cameras(self, ls: LockstepClock) -> None:
        """Held time with camera agents: before time first moves every camera agent is there
        (bounded), and after each advance every one alive has reported the newest frame the
        world published (bounded): each tracks every frame it is shown, and a tick has every
        camera's newest capture, however the machine scheduled the processes."""
        src = self.source
        if not src.wait_alive(devices.AGENT_LINKS_UP_TIMEOUT_S):
            silent = [c for c, up in src.alive.items() if not up]
            raise RunEndedError(f"failed: camera agent {', '.join(silent)} not there within "
                                f"{devices.AGENT_LINKS_UP_TIMEOUT_S:g} s", device=True)
        src.hold()
        ls.follow_frames(lambda: src.wait_published(ls.newest_frame(), HELD_CAMERA_WAIT_S))

    def _held_cameras_ready(self, ls: LockstepClock) -> tuple[int, float]:
        """Held time: every camera agent's first frame is in (the set-up's advances brought
        them), a word on robots none of them sees; the flight starts at the next frame's
        publication, as the one-camera held loop. Returns (start ns, the tick's own ms)."""
        src = self.source
        silent = [c for c in src.cameras if src.last_frame[c] < 0]
        if silent:
            raise RunEndedError(f"failed: no poses from camera agent {', '.join(silent)} in "
                                f"the first {ns_to_s(HELD_SETUP_NS):g} s of held time",
                                device=True)
        missing = src.wait_all_seen(0.0)
        if missing:
            print(f"nxtform fly: not in view of any camera: {', '.join(missing)} (they stay "
                  "stopped until seen)", file=sys.stderr)
        return ls.next_publication_ns, FUSED_TICK_MS

    def _build_flight(self, warm_ms: float) -> None:
        a, sc, info = self.a, self.sc, self.info
        assert self.source is not None and self.sink is not None and self.links is not None
        controller = make_controller(a.controller)
        cmd_latency = (info.command_latency_s if info is not None
                       else DEFAULT_COMMAND_LATENCY_S)
        radius = sc.radius
        parts = FlightParts(
            supervisor=Supervisor(sc.path, sc.formations, sc.formation, sc.n, sc.arena,
                                  sc.corridor_formation, float(radius.max()),
                                  preference=sc.preference),
            controller=controller, bases=DriveBases.from_fleet(sc.fleet), motors=self.motors,
            source=self.source, sink=self.sink,
            # from the tick's start to the motors: the tick's own work, then the link
            link_latency_s=cmd_latency + (warm_ms + 1.0) / 1e3, truth=None,
            avoidance=AvoidanceStage(radius, sc.arena, getattr(controller, "k_theta", 3.0))
            if a.avoidance else None,
            wheel_speed_cap_m_s=a.max_speed,
            events=sc.events if info is not None else tuple(
                ev for ev in sc.events if ev.kind == "switch"),
            on_world_event=self._world_event_hook(),
        )
        self.parts = parts
        self.flight = Flight(parts, sc.names, self.t_start, self.telemetry,
                             RunRecorder(sc.names), self.mcap)
        if self.mcap is not None:
            self.mcap.links = self.links
            self.mcap.begin(self.t_start_ns, arena_scene(sc.arena, path_points(
                sc.path, sc.duration_s)), obstacle_scenes(sc.events), run_meta(a, sc))
        if self.source.last is not None:  # a throw-away computation: no first-call costs
            controller.compute(self.source.last.poses.copy(), parts.supervisor.references(0.0))
        held = self.lockstep is not None
        self.view = open_view(self.inputs, self.calib, sc.fleet, a.rate, held_time=held,
                              scene=scenario_scene(sc))  # the page's map: arena, path, posts
        # At the camera's rate the loop's period is the world's frame period, the same integer
        # (`timebase.period_ns` of the same rate): from a publication, every deadline is one.
        self.loop = FixedRateLoop(a.rate, self.clock, meanwhile=self.flight.wake_writers)
        # On held time a stalled loop stalls the world with it: only a wedged process matters.
        self.watchdog = LoopWatchdog(self.links, self.loop.stop,
                                     LOOP_STALL_LOCKSTEP_S if held else LOOP_STALL_S)

    def _world_event_hook(self) -> Any:
        """How the flight hands mission events to the world: with the next advance on held
        time, by a thread of their own in real time, none on hardware."""
        if self.lockstep is not None:
            return self.lockstep.post_event
        if self.info is not None and self.sc.world_events():
            world = self.info
            self.forwarder = WorldEventForwarder(
                lambda req: world_request(world, req, timeout_s=2.0))
            return self.forwarder.post
        return None

    # ------------------------------------------------------------------------ flying

    def tick(self, t: float) -> bool:
        """One tick: the camera's silence checked, the flight's tick, the view fed."""
        src, fl = self.source, self.flight
        assert src is not None and fl is not None and self.sink is not None
        # A frame waiting in the ring means this process was late, not the camera silent.
        if src.silent_for(t) > CAMERA_SILENCE_S and not src.catch_up():
            self.silent = True
            self.sink.stop_all()
            return False
        keep = fl.tick(t)
        if self.mcap is not None:
            self.mcap.image(t, src.last_image, src.frames_used)
        assert self.watchdog is not None
        self.watchdog.beat()
        if self.view is not None and src.last_image is not None and src.last is not None:
            sup = self.parts.supervisor
            rel = t - fl.t0
            tgt = sup.target(rel)
            self.view.offer(src.last_image, fl.last_seen, src.last.seen,
                            sup.references(rel)[:, :2], (tgt.x, tgt.y), fl.last_error, rel,
                            sup.current)
        return keep

    def fly(self) -> tuple[str, int]:
        loop, watchdog, flight = self.loop, self.watchdog, self.flight
        assert loop is not None and watchdog is not None and flight is not None
        self.clock.sleep_until_ns(self.t_start_ns)
        with watchdog, Progress(flight, self.clock, self.sc.duration_s, self.a.quiet):
            # The loop thread only, once the others are started; not on held time (no deadline
            # to keep, and the held loop computes flat out: a RR one starves the world).
            rt = realtime_thread() if self.lockstep is None else ""
            if rt:
                self.scheduling = f"{self.scheduling}, loop {rt}"
            elif self.lockstep is None and not os.environ.get(ENV_NO_PRIORITY):
                print("nxtform fly: real-time scheduling not granted to the loop (it needs root, "
                      "CAP_SYS_NICE or an rtprio limit, see README): on a busy machine expect "
                      "deadline misses", file=sys.stderr)
            loop.run(self.tick, self.sc.duration_s)
        if self.silent:
            return f"stopped: the camera gave no frame for {CAMERA_SILENCE_S:g} s", 1
        if watchdog.fired:
            return f"stopped: the loop did not tick for {watchdog.stall_s:g} s", 1
        if loop.stop_requested:
            return "stopped by SIGTERM", 0
        return "completed", 0

    def stop_loop(self) -> None:
        if self.loop is not None:
            self.loop.stop()

    # ------------------------------------------------------------------------ ending

    def brake(self) -> None:
        if self.links is not None:
            if self.lockstep is not None:  # the last tick's commands written (no held time
                self.links.flush()         # passes), not dropped for the brakes by chance
            self.links.stop_all()  # first of all: every motor braked
        if self.lockstep is not None:
            try:
                self.lockstep.release()  # the brakes land, and the world runs free again
            except Exception as exc:
                print(f"nxtform fly: handing the world's clock back: {exc}", file=sys.stderr)

    def release(self) -> None:
        if self.forwarder is not None:
            self.forwarder.close(3.0)
        if self.fused and self.source is not None:  # before the session it shares closes
            self.source.close()
        if self.links is not None:
            self.links.close_all()
        if self.view is not None:
            self.view.close()
        self.inputs.close()  # the view's server and video, if no view took them
        if self.frames is not None:
            self.frames.close()
        self.telemetry.close()
        if self.mcap is not None:
            self.mcap.drain()

    def end(self) -> None:
        self.priority_before.restore()  # a run inside a longer-lived process leaves it as it was
        if self.mcap is not None:
            self.mcap.close()  # after the summary went into it; on every way out
        if self.agents is not None:  # they brake their robots as they go, before the world
            self.agents.stop()
        if self.world_proc is not None:
            stop_world(self.world_proc)
        elif self.launch is not None:  # launched, but the run ended before it was connected
            self.launch.stop()

    def cause(self) -> str:
        """A world this run started tells in its log why it failed (one that did not start at
        all said so in the status already)."""
        return devices.world_log_tail(self.out) if self.world_proc is not None else ""

    def summary(self, status: str) -> dict[str, Any]:
        s = run_summary(self, status)
        s["mission"] = self.sc.name
        if self.flight is not None:
            s.update(self.flight.behaviour_summary([ev.at_s for ev in self.sc.events]))
        s["scheduling"] = self.scheduling
        if self.lockstep is not None:
            s["lockstep"] = self.lockstep.stats()
        if self.forwarder is not None:
            s["world_events"] = self.forwarder.stats()
        if self.agents is not None:
            s["agents"] = {"hosts": self.agents.hosts.agents, "exit_codes": self.agents.exits()}
        if self.mcap is not None:
            s["mcap"] = self.mcap.stats()
            self.mcap.write_summary(s)
        return s


def open_view(inputs: RunInputs, calib: CameraCalibration, fleet: Any, rate_hz: float,
              held_time: bool = False, scene: Any = None) -> ViewFeeder | None:
    """The live view on the server (`--view PORT`) and the video (`--video FILE`) opened with
    the inputs, or None; on held time one every n ticks (`run_inputs.view_every`), so a video
    plays at true speed."""
    if inputs.server is None and inputs.video is None:
        return None
    heights = np.array([r.marker_height_m for r in fleet.robots])
    annotator = ViewAnnotator(calib, fleet.names(), heights)
    every = view_every(rate_hz, held_time)[0]
    server, video = inputs.take_view()
    return ViewFeeder(annotator, server, video, max_fps=VIEW_FPS, held_every=every,
                      scene=scene).start()


# ------------------------------------------------------------------------------ summary


def run_summary(r: WholeLoop, status: str) -> dict[str, Any]:
    """summary.json of a whole-loop run, whatever stage it ended at (figures of what ran)."""
    a, sc, info = r.a, r.sc, r.info
    s: dict[str, Any] = {
        "status": status, "formation": sc.formation, "controller": a.controller,
        "path": a.path, "robots": sc.n, "seed": sc.seed,
        "mode": "fast" if a.fast else "realtime",
        "sim": "full" if info is not None else "hardware", "duration_s": sc.duration_s,
        "motors": r.motors_from, "lease_s": LEASE_S,
        "world_pid": getattr(info, "pid", None), "world_shm": getattr(info, "shm", None),
        "formation_rms_m": None, "formation_max_m": None, "settle_time_s": None,
        "collisions": None, "min_pair_distance_m": None, "deadline_misses": None,
    }
    metric_rec = _formation_figures(r, s)
    _timing_figures(r, s)
    _device_figures(r, s)
    _never_seen(r, s)
    if metric_rec is not None and metric_rec.t:
        made = r.flight.p.supervisor.transitions if r.flight is not None else []
        draw_trajectories(metric_rec, r.out,
                          f"{sc.formation}, {sc.n} robots, {a.path}, {a.controller}, whole loop",
                          flight_events(metric_rec, made, sc.events))
    return s


def _formation_figures(r: WholeLoop, s: dict[str, Any]) -> RunRecorder | None:
    """Formation, collision and clearance figures into `s`: from the world's true poses in a
    dry run, the tracker's estimates on hardware. Returns the recorder they came from."""
    rec = r.flight.recorder if r.flight is not None else None
    metric_rec, world = rec, None
    if r.info is not None and rec is not None and rec.t:
        try:
            metric_rec, world = truth_recorder(
                rec, r.info, r.out, r.t_start, r.mcap.write_truth if r.mcap else None)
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
    return metric_rec


def _never_seen(r: WholeLoop, s: dict[str, Any]) -> None:
    """Robots the camera never measured count against the run: named in `never_seen`, and
    the formation is not `settled` without them (its figures are over the robots it saw)."""
    src = r.source
    if src is None or r.loop is None or not r.loop.stats.ticks:
        return
    last_seen = src.last_seen_s() if r.fused else src.tracker.last_seen
    never = [name for name, t in zip(r.sc.names, last_seen, strict=True)
             if not np.isfinite(t)]
    s["never_seen"] = never
    if never:
        s["settled"] = False


def _timing_figures(r: WholeLoop, s: dict[str, Any]) -> None:
    """The loop's ticks and deadline misses, and end-to-end latency, into `s`."""
    if r.loop is not None:
        st = r.loop.stats
        s.update(st.summary(skip_first=min(30, st.ticks // 10)))
        s["skipped_slots"] = st.skipped_slots
        s.update(_miss_figures(st))
    if r.sink is not None:
        s["latency_p50_ms"] = percentile_ms(r.sink.latency_s, 50)
        s["latency_p99_ms"] = percentile_ms(r.sink.latency_s, 99)
    if r.flight is not None:
        s["link_latency_s"] = r.flight.p.link_latency_s
        s["frame_age_at_tick_p50_ms"] = percentile_ms(r.flight.recorder.latency_s, 50)


def _device_figures(r: WholeLoop, s: dict[str, Any]) -> None:
    """What the camera, the links, the watchdog and the telemetry saw, into `s`."""
    src = r.source
    if src is not None and r.fused:  # camera agents: pose ages, rejected messages, frames
        s["camera"] = src.summary()
    elif src is not None:
        s["camera"] = {
            "frames_used": src.frames_used, "stale_ticks": src.stale_reads,
            "unseen_robot_ticks": src.unseen_robot_ticks,
            "track_p50_ms": float(np.median(src.track_ms)) if src.track_ms else None,
            "track_p99_ms": float(np.percentile(src.track_ms, 99)) if src.track_ms else None,
            "torn_frames": getattr(src.frames, "torn", None),
            # robots found only by the tracker's safety net (OpenCV's defaults in the windows
            # the tuned search found nothing in), and those it did not find either
            "net_rescues": src.tracker.net_rescues, "net_misses": src.tracker.net_misses,
        }
    if r.watchdog is not None:
        s["watchdog_fired"] = r.watchdog.fired
    if r.links is not None:
        s["links"] = r.links.stats()
    s["telemetry_rows"] = r.telemetry.rows_written
    s["telemetry_dropped"] = r.telemetry.dropped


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


