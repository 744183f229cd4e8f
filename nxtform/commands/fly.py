"""`nxtform fly`: run a formation mission; `--dry-run` flies simulated robots in hw_mock's world."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hw_mock.direct import DirectMotors, TruthSensor
from hw_mock.world import MotorModel, RobotBody, World, WorldParams
from nxtform.cli import UsageError
from nxtform.config import ArenaConfig, FleetConfig, load_arena, load_fleet, mock_fleet
from nxtform.control.formation import load_formations, min_slot_distance, slot_states
from nxtform.control.reference import PATH_KINDS, ReferencePath, default_path, load_path
from nxtform.control.tracking import CONTROLLERS, make_controller
from nxtform.drive.diffdrive import DriveBases, MotorCalibration
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.flight import Flight, FlightParts
from nxtform.runtime.loop import FixedRateLoop, RealClock, SimClock
from nxtform.runtime.mission import Mission, MissionEvent, check_robot_names, load_mission
from nxtform.runtime.report import (
    RunRecorder,
    formation_summary,
    plot_trajectories,
    write_summary,
)
from nxtform.runtime.supervisor import Supervisor, finite_or_none
from nxtform.runtime.telemetry import TelemetryWriter


def register(sub: Any) -> None:
    p = sub.add_parser("fly", help="fly the team in formation along a path")
    p.add_argument("--formation", default="wedge", help="formation name from --formations")
    p.add_argument("--dry-run", action="store_true", help="simulated robots, no hardware")
    p.add_argument("--robots", type=int, default=4, help="team size (dry run)")
    p.add_argument("--path", default="circle", help=f"{'|'.join(PATH_KINDS)} or a YAML file")
    p.add_argument("--duration", type=float, default=60.0, help="seconds to fly")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulated world")
    p.add_argument("--rate", type=float, default=30.0, help="control rate, Hz")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<time>)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="fast", action="store_false",
                      help="wall-clock time (the default)")
    mode.add_argument("--fast", dest="fast", action="store_true",
                      help="dry run on simulated time, as fast as the machine goes: nxtform "
                           "holds the world's clock (the same pipeline, about 2-3x real time)")
    p.set_defaults(fast=False)
    p.add_argument("--controller", default="vf", choices=sorted(CONTROLLERS))
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"))
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"))
    p.add_argument("--formations", type=Path, default=Path("configs/formations.yaml"))
    p.add_argument("--noise-mm", type=float, default=1.0,
                   help="--sim direct: pose noise (std)")
    p.add_argument("--delay-ms", type=float, default=50.0, help="--sim direct: pose delay")
    p.add_argument("--quiet", action="store_true", help="no live progress")
    p.add_argument("--mission", type=Path, default=None,
                   help="mission YAML (path, arena, team, formation, timeline of events)")
    p.add_argument("--no-avoidance", dest="avoidance", action="store_false",
                   help="fly the bare law: no obstacle field, no safety filter")
    p.add_argument(
        "--sim", choices=("direct", "full"), default=None,
        help="dry run: 'full' (the default) runs hw_mock as its own process (camera frames, "
             "mock bricks on ptys) and the whole camera-to-brick pipeline, with --fast on the "
             "world's clock held by nxtform (simulated time); 'direct' reads true poses with "
             "noise and delay and sets motor power in process (the control law alone, fast)",
    )
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   help="camera calibration (intrinsics and floor pose)")
    p.add_argument("--camera-device", type=Path, default=Path("configs/camera_device.yaml"),
                   help="the camera device: index, size, fps, fixed exposure (hardware runs)")
    p.add_argument("--motors", type=Path, default=Path("calibration/motors.yaml"))
    p.add_argument("--view", type=int, default=None, metavar="PORT",
                   help="serve the annotated camera view as MJPEG on 127.0.0.1:PORT")
    p.add_argument("--video", type=Path, default=None, help="write the annotated view to FILE")
    p.set_defaults(func=run)


def _check_args(a: argparse.Namespace) -> None:
    if not 1 <= a.robots <= 100:
        raise UsageError(f"--robots: expected 1 to 100, got {a.robots}")
    if not a.duration > 0:
        raise UsageError(f"--duration: expected seconds > 0, got {a.duration}")
    if not 1.0 <= a.rate <= 1000.0:
        raise UsageError(f"--rate: expected 1 to 1000 Hz, got {a.rate}")
    if a.noise_mm < 0 or a.delay_ms < 0:
        raise UsageError("--noise-mm and --delay-ms: expected values >= 0")


def _path(a: argparse.Namespace, centre: tuple[float, float]) -> ReferencePath:
    if a.path in PATH_KINDS:
        return default_path(a.path, centre)
    if Path(a.path).suffix in (".yaml", ".yml") or Path(a.path).exists():
        return load_path(a.path)
    kinds = ", ".join(PATH_KINDS)
    raise UsageError(f"--path: expected one of {kinds} or a YAML file, got {a.path!r}")


def _dry_fleet(a: argparse.Namespace) -> FleetConfig:
    """The first N robots of the fleet file when it has enough, else N mock robots like them."""
    if a.fleet.exists():
        fleet = load_fleet(a.fleet)
        if len(fleet.robots) >= a.robots:
            return FleetConfig(fleet.robots[: a.robots], fleet.source)
        r0 = fleet.robots[0]
        return mock_fleet(
            a.robots, wheel_radius_m=r0.wheel_radius_m, track_m=r0.track_m,
            marker_size_m=r0.marker_size_m, marker_height_m=r0.marker_height_m,
            radius_m=r0.radius_m,
        )
    return mock_fleet(a.robots)


def start_poses(
    refs: np.ndarray,
    rng: np.random.Generator,
    min_gap_m: float,
    spread_m: float = 0.08,
    clearance: Callable[[np.ndarray], np.ndarray] | None = None,
    radius_m: float = 0.09,
) -> np.ndarray:
    """Robots placed by hand near their slots: a few cm off, heading within 25 degrees, never
    closer than `min_gap_m` centre to centre and never on an obstacle (a person would not place
    them touching). `clearance(xy)` gives the distance to the nearest obstacle surface."""
    n = len(refs)
    for _ in range(200):
        out = refs[:, :3].copy()
        out[:, :2] += rng.uniform(-spread_m, spread_m, (n, 2))
        out[:, 2] += rng.uniform(-math.radians(25), math.radians(25), n)
        free = clearance is None or bool((clearance(out[:, :2]) > radius_m + 0.03).all())
        if min_slot_distance(out[:, :2]) >= min_gap_m and free:
            return out
    raise UsageError(
        "cannot place the robots near their starting slots: an obstacle or wall is in the way "
        "of the formation at t = 0 (move the obstacle, or start the path elsewhere)"
    )


class _Progress:
    """Prints a status line about once a second from its own thread (never the loop's)."""

    def __init__(self, flight: Flight, clock: Any, duration: float, quiet: bool) -> None:
        self.flight, self.clock, self.duration = flight, clock, duration
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="progress")
        self.quiet = quiet

    def __enter__(self) -> _Progress:
        if not self.quiet:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        if not self.quiet and sys.stderr.isatty():
            print(file=sys.stderr)

    def _run(self) -> None:
        tty = sys.stderr.isatty()
        while not self._stop.wait(1.0 if tty else 5.0):
            t = self.clock.now() - self.flight.t0
            e = self.flight.last_error * 100
            line = (
                f"t {t:6.1f}/{self.duration:.0f} s   slot error mean {np.mean(e):5.1f} cm"
                f"   worst {np.max(e):5.1f} cm"
            )
            print(("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr)


def run(a: argparse.Namespace) -> int:
    _check_args(a)
    formations = load_formations(a.formations)
    if a.formation not in formations:
        raise UsageError(
            f"--formation: expected one of {', '.join(formations)} (from {a.formations}), "
            f"got {a.formation!r}"
        )
    if a.sim is None:
        a.sim = "full"
    if not a.dry_run or a.sim == "full":
        try:
            from nxtform.runtime.whole_loop import run_whole_loop
        except ImportError:
            raise UsageError(
                "the camera-to-brick pipeline is not built yet; use --dry-run --sim direct"
            ) from None
        return run_whole_loop(a, formations)
    mission = _mission(a, formations)
    arena, path = mission.arena, mission.path
    a.formation, a.robots, a.duration = mission.formation, mission.robots, mission.duration_s
    spec = formations[a.formation]
    fleet = _dry_fleet(a)
    check_robot_names(mission, fleet.names())
    n = len(fleet.robots)
    slots = spec.slots_for(n)
    clearance = 2 * max(r.radius_m for r in fleet.robots)
    if min_slot_distance(slots) < clearance:
        raise UsageError(
            f"formation {a.formation}: slots {min_slot_distance(slots):.2f} m apart, expected at "
            f"least {clearance:.2f} m (two robot radii from {fleet.source})"
        )
    _warn_if_infeasible(path, slots, a.duration, a.formation, arena, clearance / 2)
    out = a.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)

    rng = np.random.default_rng(a.seed)
    refs0 = slot_states(path.state(0.0), slots)
    bodies = [
        RobotBody(r.name, r.wheel_radius_m, r.track_m, r.radius_m, r.left_port, r.right_port,
                  r.motor_direction)
        for r in fleet.robots
    ]
    clock: SimClock | RealClock
    clock = SimClock(0.0) if a.fast else RealClock()
    t0 = clock.now()
    placed = World(bodies, refs0[:, :3], WorldParams(), a.seed)
    placed.set_obstacles(arena.circles_array(), arena.walls_array())
    starts = start_poses(refs0, rng, clearance + 0.02, clearance=placed.obstacle_clearance,
                         radius_m=clearance / 2)
    world = World(bodies, starts, WorldParams(motor=MotorModel()), a.seed, t0)
    if isinstance(clock, SimClock):
        clock.on_advance = world.advance_to
    world.set_obstacles(arena.circles_array(), arena.walls_array())
    sensor = TruthSensor(world, a.noise_mm / 1000, math.radians(0.3) * (a.noise_mm > 0),
                         a.delay_ms / 1000, a.seed)
    radius = np.array([r.radius_m for r in fleet.robots])
    controller = make_controller(a.controller)
    parts = FlightParts(
        supervisor=Supervisor(path, formations, a.formation, n, arena, mission.corridor_formation,
                              float(radius.max())),
        controller=controller,
        bases=DriveBases.from_fleet(fleet),
        motors=MotorCalibration.nominal(n),
        source=sensor,
        sink=DirectMotors(world),
        truth=lambda t: world.pose_at(t),
        avoidance=AvoidanceStage(radius, arena, getattr(controller, "k_theta", 3.0))
        if a.avoidance else None,
        events=mission.events,
        on_world_event=lambda ev: _act_out(ev, world, sensor, fleet.names()),
    )
    names = fleet.names()
    telemetry = TelemetryWriter(out / "telemetry.csv", names)
    recorder = RunRecorder(names)
    flight = Flight(parts, names, t0, telemetry, recorder)
    loop = FixedRateLoop(a.rate, clock)
    previous = signal.signal(signal.SIGTERM, lambda *_: loop.stop())
    status = "completed"
    try:
        with _Progress(flight, clock, a.duration, a.quiet):
            loop.run(flight.tick, a.duration)
        if loop.stop_requested:
            status = "stopped by SIGTERM"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except BaseException as exc:
        status = f"failed: {type(exc).__name__}: {exc}"
        raise
    finally:
        parts.sink.stop_all()
        signal.signal(signal.SIGTERM, previous)
        telemetry.close()
        summary = {
            "status": status,
            "mission": mission.name,
            "formation": a.formation,
            "controller": a.controller,
            "path": a.path,
            "robots": n,
            "seed": a.seed,
            "mode": "fast" if a.fast else "realtime",
            "sim": "direct",
            "duration_s": a.duration,
            **formation_summary(recorder),
            "min_pair_distance_m": world.min_pair_distance if n > 1 else None,
            "collisions": world.collisions + world.obstacle_collisions,
            "robot_collisions": world.collisions,
            "obstacle_collisions": world.obstacle_collisions,
            "min_obstacle_clearance_m": finite_or_none(world.min_obstacle_clearance),
            **flight.behaviour_summary([ev.at_s for ev in mission.events]),
            **loop.stats.summary(skip_first=min(30, loop.stats.ticks // 10)),
            "latency_p50_ms": _pct(recorder.latency_s, 50),
            "latency_p99_ms": _pct(recorder.latency_s, 99),
            "telemetry_rows": telemetry.rows_written,
            "telemetry_dropped": telemetry.dropped,
        }
        write_summary(out / "summary.json", summary)
        try:
            plot_trajectories(recorder, out / "trajectories.png",
                              f"{mission.name}: {a.formation}, {n} robots, {a.controller}")
        except Exception as exc:  # the plot is a convenience; never lose the summary for it
            print(f"nxtform fly: could not draw trajectories.png: {exc}", file=sys.stderr)
    _print_summary(summary, out)
    return 0


def _warn_if_infeasible(path: ReferencePath, slots: np.ndarray, duration: float, name: str,
                        arena: ArenaConfig, radius_m: float) -> None:
    """Say so when a slot must go faster than the robots can, or runs off the arena (closer to
    its edge than a robot's radius): there the formation cannot hold."""
    v_max = FlightParts.v_max or math.inf
    fastest, worst_out = 0.0, 0.0
    for t in np.linspace(0.0, duration, 200):
        refs = slot_states(path.state(t), slots)
        fastest = max(fastest, float(refs[:, 3].max()))
        out = np.maximum.reduce([arena.x_min + radius_m - refs[:, 0],
                                 refs[:, 0] - (arena.x_max - radius_m),
                                 arena.y_min + radius_m - refs[:, 1],
                                 refs[:, 1] - (arena.y_max - radius_m)])
        worst_out = max(worst_out, float(out.max()))
    if fastest > 0.9 * v_max:
        print(
            f"nxtform fly: warning: formation {name} on this path needs slot speeds up to "
            f"{fastest:.2f} m/s, the robots are limited to {v_max:.2f} m/s: expect it to stretch",
            file=sys.stderr,
        )
    if worst_out > 0.0:
        print(
            f"nxtform fly: warning: formation {name} on this path puts slots up to "
            f"{worst_out * 100:.0f} cm past the arena's edge (less a robot's radius, "
            f"{arena.source}): the walls will hold those robots off their slots",
            file=sys.stderr,
        )


def _mission(a: argparse.Namespace, formations: dict) -> Mission:
    """The mission file, or a one-line mission made of the command's options."""
    if a.mission is not None:
        return load_mission(a.mission, formations)
    arena = load_arena(a.arena)
    return Mission("cli", _path(a, arena.centre), arena, a.robots, a.formation, a.duration)


def _act_out(ev: MissionEvent, world: World, sensor: TruthSensor, names: list[str]) -> None:
    """What a mission event does to the simulated world (a dry run only)."""
    if ev.kind in ("lose", "restore"):
        i = names.index(ev.target)
        world.set_enabled(i, ev.kind == "restore")
        sensor.hidden[i] = ev.kind == "lose"
    elif ev.kind == "add_obstacle" and ev.obstacle is not None:
        o = ev.obstacle
        world.set_obstacles(np.vstack([world.obstacles, [o.x, o.y, o.radius]]), world.walls)


def _pct(values: list[float], q: float) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q) * 1e3) if v.size else None


def _print_summary(s: dict[str, Any], out: Path) -> None:
    def f(key: str, scale: float = 1.0, unit: str = "") -> str:
        v = s.get(key)
        return "n/a" if v is None else f"{v * scale:.2f}{unit}"

    print(
        f"{s['status']}: formation RMS {f('formation_rms_m', 100, ' cm')}, "
        f"max {f('formation_max_m', 100, ' cm')}, settled after {f('settle_time_s', 1, ' s')}, "
        f"collisions {s['collisions']}, min pair distance {f('min_pair_distance_m', 1, ' m')}, "
        f"loop {f('loop_rate_hz', 1, ' Hz')}, deadline misses {s['deadline_misses']}, "
        f"tick p99 {f('tick_p99_ms', 1, ' ms')}\n"
        f"wrote {out}/{', '.join(_written(out))}"
    )


# What a run leaves in its folder, in the order a reader wants them named.
RUN_FILES = ("telemetry.csv", "summary.json", "trajectories.png", "truth.csv",
             "world_summary.json", "world.log")


def _written(out: Path) -> list[str]:
    """The run's files that are there (a run that failed at start has only some of them)."""
    return [name for name in RUN_FILES if (out / name).exists()]
