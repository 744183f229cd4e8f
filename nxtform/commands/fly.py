"""`nxtform fly`: run a formation mission; `--dry-run` flies simulated robots in hw_mock's world.

The composition root of a flight: the options say what is flown (resolved once into a
`Scenario`) and how (the whole loop on hardware or against a world process, or `--sim direct`,
the law alone in process). Only this package imports hw_mock, and only for `--sim direct`.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

from nxtform.commands._inputs import (
    HelpFormatter,
    count,
    number,
    output_file,
    output_folder,
    port,
)
from nxtform.control.reference import PATH_KINDS
from nxtform.control.tracking import CONTROLLERS
from nxtform.errors import UsageError
from nxtform.nominal import V_MAX_M_S
from nxtform.scenario.resolve import ScenarioOptions, resolve, warn_if_infeasible
from nxtform.scenario.scenario import Scenario
from nxtform.simlink.world import ENV_WORLD, WorldLaunch, held_world_args, launch_world

MAX_ROBOTS = 100
DRY_RUN_ROBOTS = 4
MAX_DURATION_S = 24 * 3600.0
# Above the motors' own top speed (about 0.49 m/s for the nominal motor on 2.8 cm wheels) a cap
# has no effect; a value this far above is a typo (cm/s for m/s, say).
MAX_SPEED_CAP_M_S = 1.0
# `--foxglove` without a port: Foxglove's own default (runtime.foxglove_live.DEFAULT_PORT; not
# imported here, so that building the parser does not load foxglove-sdk).
FOXGLOVE_PORT = 8765


EPILOG = """\
examples (the shipped files in configs/):
  nxtform fly --dry-run                                   4 simulated robots, wedge, circle, 60 s
  nxtform fly --dry-run --fast --mission configs/missions/loss_recovery.yaml
  nxtform fly --dry-run --fast --mission configs/missions/obstacles.yaml --video run.mp4
  nxtform fly --dry-run --formation column --path figure8 --view 8080
  nxtform fly --dry-run --foxglove                        live in Foxglove: ws://127.0.0.1:8765
  nxtform fly --dry-run --agents 2 --cameras 2 --path line --duration 30
                                                          an 8 m floor, two cameras, all agents
  nxtform fly --max-speed 0.1 --duration 20               a first flight on hardware, slowly

Formations are those of configs/formations.yaml (wedge, column, row, diamond, echelon, ...),
the arena configs/arena.yaml, the robots configs/fleet.yaml. A run writes runs/<time>/
(telemetry.csv, summary.json, trajectories.png); a run that fails half-way says where its
output so far went. Without --dry-run every exit path brakes every motor, and a robot whose
host dies (or whose Bluetooth drops) stops by itself within about 0.3 s (the brick-side lease).
"""


def register(sub: Any) -> None:
    p = sub.add_parser("fly", help="fly the team in formation along a path",
                       description=__doc__.splitlines()[0].split(": ", 1)[1],
                       epilog=EPILOG, formatter_class=HelpFormatter)
    _what_options(p)
    _how_options(p)
    _file_options(p)
    _sim_options(p)
    _agent_options(p)
    p.set_defaults(func=run, fast=False)


def _what_options(p: argparse.ArgumentParser) -> None:
    """What is flown: the formation, the path, the team, the mission."""
    p.add_argument("--formation", default="wedge",
                   help="formation name from --formations")
    p.add_argument("--path", default="circle",
                   help=f"reference path: {'|'.join(PATH_KINDS)} around the arena's centre, "
                        "or a path YAML file")
    p.add_argument("--robots", type=count("robots", 1, MAX_ROBOTS), default=None, metavar="N",
                   help=f"team size of a dry run (default: {DRY_RUN_ROBOTS}): the first N "
                        "robots of --fleet, and mock robots like them beyond it; on hardware "
                        "the team is the fleet file's robots")
    p.add_argument("--duration", type=number("seconds", 0.0, MAX_DURATION_S, lo_open=True),
                   default=60.0, metavar="S", help="how long to fly (default: %(default)s s)")
    p.add_argument("--mission", type=Path, default=None, metavar="FILE",
                   help="mission YAML: path, arena, team, formation and a timeline of events "
                        "(e.g. configs/missions/loss_recovery.yaml); it replaces --formation, "
                        "--path, --robots and --duration (default: none)")
    p.add_argument("--seed", type=count("a seed", 0), default=1, metavar="K",
                   help="seed of the simulated world: start poses, motors, noise")


def _how_options(p: argparse.ArgumentParser) -> None:
    """How it is flown: the controller, its rate, its speed, the run's clock and output."""
    p.add_argument("--dry-run", action="store_true",
                   help="simulated robots, camera and bricks (hw_mock), no hardware")
    p.add_argument("--controller", default="vf", choices=sorted(CONTROLLERS),
                   help="vf: the paper's vector-field law; pursuit: a baseline")
    p.add_argument("--rate", type=number("a control rate in Hz", 1.0, 1000.0), default=30.0,
                   metavar="HZ", help="control rate (default: %(default)s Hz)")
    p.add_argument("--max-speed", type=number("a speed in m/s", 0.0, MAX_SPEED_CAP_M_S,
                                              lo_open=True),
                   default=None, metavar="M_S",
                   help="cap on every wheel's speed over the floor, and so on each robot's, "
                        "in m/s: fly a first flight slowly, e.g. --max-speed 0.1 (default: no "
                        f"cap below the nominal top speed, {V_MAX_M_S:g} m/s forward, and each "
                        "wheel up to its motor's full power)")
    p.add_argument("--no-avoidance", dest="avoidance", action="store_false",
                   help="fly the bare law: no obstacle field, no safety filter (default: "
                        "avoidance on)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="fast", action="store_false",
                      help="wall-clock time (the default)")
    mode.add_argument("--fast", dest="fast", action="store_true",
                      help="dry run on simulated time, as fast as the machine goes: nxtform "
                           "holds the world's clock (the same pipeline, about 3-4x real time "
                           "for 4 robots on 2 cores; the same result every run)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: runs/<date>-<time>)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--no-mcap", dest="mcap", action="store_false",
                   help="no run.mcap (default: write it beside telemetry.csv, docs/telemetry.md)")
    p.add_argument("--mcap-images", type=count("a frame count", 0), default=None, metavar="N",
                   help="run.mcap keeps one camera frame in N as JPEG, 0 for none (default: 3)")
    p.add_argument("--view", type=port, default=None, metavar="PORT",
                   help="serve the annotated camera view as MJPEG on 127.0.0.1:PORT, e.g. "
                        "8080 (default: none)")
    p.add_argument("--video", type=Path, default=None, metavar="FILE",
                   help="write the annotated camera view to FILE: .mp4, .avi or .mkv "
                        "(default: none)")
    p.add_argument("--foxglove", type=port, nargs="?", const=FOXGLOVE_PORT, default=None,
                   metavar="PORT",
                   help="serve run.mcap's channels live to Foxglove over its WebSocket "
                        f"protocol on 127.0.0.1:PORT (PORT omitted: {FOXGLOVE_PORT}; "
                        "docs/foxglove.md) (default: none)")
    p.add_argument("--foxglove-host", default=None, metavar="ADDR",
                   help="with --foxglove: serve on ADDR instead of 127.0.0.1, e.g. 0.0.0.0: "
                        "the robots' data is then reachable from the network (default: "
                        "127.0.0.1)")


def _file_options(p: argparse.ArgumentParser) -> None:
    """The configuration and calibration files."""
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="the robots: marker ids and sizes, bricks, wheels")
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"), metavar="FILE",
                   help="the arena: size, walls, obstacles, reference markers")
    p.add_argument("--formations", type=Path, default=Path("configs/formations.yaml"),
                   metavar="FILE", help="the formations by name")
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   metavar="FILE", help="camera calibration: intrinsics and floor pose")
    p.add_argument("--camera-device", type=Path, default=Path("configs/camera_device.yaml"),
                   metavar="FILE",
                   help="the camera device: index, size, fps, fixed exposure (hardware runs)")
    p.add_argument("--motors", type=Path, default=Path("calibration/motors.yaml"),
                   metavar="FILE",
                   help="motor calibration from `nxtform calibrate motors` (nominal when "
                        "missing)")


def _sim_options(p: argparse.ArgumentParser) -> None:
    """The dry run's simulation."""
    p.add_argument(
        "--sim", choices=("direct", "full"), default=None,
        help="dry run: 'full' (the default) runs hw_mock as its own process (camera frames, "
             "mock bricks on ptys) and the whole camera-to-brick pipeline, with --fast on the "
             "world's clock held by nxtform (simulated time); 'direct' reads true poses with "
             "noise and delay and sets motor power in process (the control law alone, fast)",
    )
    p.add_argument("--noise-mm", type=number("a noise in mm", 0.0, 1000.0), default=1.0,
                   metavar="MM", help="--sim direct: pose noise, std (default: %(default)s mm)")
    p.add_argument("--delay-ms", type=number("a delay in ms", 0.0, 10_000.0), default=50.0,
                   metavar="MS", help="--sim direct: pose delay (default: %(default)s ms)")


MAX_AGENTS = 16
MAX_CAMERAS = 4


def _agent_options(p: argparse.ArgumentParser) -> None:
    """Robots held by brick agents over Zenoh (docs/agents.md); without them, one process."""
    p.add_argument("--hosts", type=Path, default=None, metavar="FILE",
                   help="which robots brick agents hold (`nxtform agent bricks`), reached over "
                        "Zenoh: fleet id, controller name, key file, endpoints, agents and their "
                        "robots (docs/agents.md); the others stay on this process's links "
                        "(default: none, every link in this process)")
    p.add_argument("--agents", type=count("an agent count", 1, MAX_AGENTS), default=None,
                   metavar="N",
                   help="dry run: start N brick agents over the world's mock bricks, each with "
                        "about 1/N of the robots, all on 127.0.0.1, and fly through them; with "
                        "--cameras, a camera agent per camera too (default: none)")
    p.add_argument("--cameras", type=count("a camera count", 2, MAX_CAMERAS), default=None,
                   metavar="N",
                   help="dry run with --agents: a floor N times as long (along x) as --arena's, "
                        "seen by N cameras in a row, neighbours overlapping; the world draws "
                        "each, a camera agent tracks each and the flight flies on their poses "
                        "fused (docs/agents.md) (default: one camera, tracked in this process)")


def _check_agent_args(a: argparse.Namespace) -> None:
    agents, hosts = getattr(a, "agents", None), getattr(a, "hosts", None)
    if agents is not None and hosts is not None:
        raise UsageError(f"--agents {agents}: expected either --agents (a dry run's own agents) "
                         f"or --hosts {hosts}, not both")
    opt = f"--agents {agents}" if agents is not None else f"--hosts {hosts}"
    if agents is None and hosts is None:
        return
    if agents is not None and not a.dry_run:
        raise UsageError(f"{opt}: the dry run's agents need --dry-run (on hardware start "
                         "`nxtform agent bricks` on each host and give --hosts FILE)")
    if a.sim == "direct":
        raise UsageError(f"{opt}: brick agents need bricks: not with --sim direct")
    if hosts is not None and hosts.is_dir():
        raise UsageError(f"--hosts {hosts}: expected a file, got a folder")


def _check_camera_args(a: argparse.Namespace) -> None:
    """`--cameras N` is a dry run's own world, seen by camera agents."""
    n = getattr(a, "cameras", None)
    if n is None:
        return
    if not a.dry_run or getattr(a, "agents", None) is None:
        raise UsageError(f"--cameras {n}: expected with --dry-run --agents K (camera agents "
                         "track the cameras; on hardware list them in the --hosts file's "
                         "cameras:)")
    if a.mission is not None:
        raise UsageError(f"--cameras {n}: expected --arena and --path, not --mission "
                         f"{a.mission} (a mission names its own arena)")
    if a.view is not None or a.video is not None:
        raise UsageError(f"--cameras {n}: the frames stay with the camera agents: not with "
                         "--view or --video")
    if os.environ.get(ENV_WORLD):
        raise UsageError(f"--cameras {n}: the dry run's own world only ({ENV_WORLD} names a "
                         "running one, whose cameras are its own)")


def _check_args(a: argparse.Namespace) -> None:
    """What the types alone cannot say: options that do not go together, the output paths."""
    if a.fast and not a.dry_run:
        raise UsageError("--fast: simulated time needs --dry-run (hardware runs in real time)")
    if a.sim is not None and not a.dry_run:
        raise UsageError(f"--sim {a.sim}: the simulation needs --dry-run")
    if a.sim == "direct" and (a.view is not None or a.video is not None):
        raise UsageError("--view/--video: the annotated camera view needs camera frames: not "
                         "with --sim direct (use --sim full)")
    if a.foxglove_host is not None and a.foxglove is None:
        raise UsageError(f"--foxglove-host {a.foxglove_host}: expected with --foxglove [PORT] "
                         "(the address of the live server it asks for)")
    _check_agent_args(a)
    _check_camera_args(a)
    if a.out is not None:
        output_folder(a.out, "--out")
    if a.video is not None:
        output_file(a.video, "--video")
    for opt, path in (("--mission", a.mission), ("--camera", a.camera)):
        if path is not None and path.is_dir():
            raise UsageError(f"{opt} {path}: expected a file, got a folder")


def scenario_options(a: argparse.Namespace) -> ScenarioOptions:
    """What the command's options say is flown."""
    return ScenarioOptions(formation=a.formation, robots=a.robots, path=a.path,
                           duration_s=a.duration, seed=a.seed, fleet=a.fleet, arena=a.arena,
                           formations=a.formations, mission=a.mission, dry_run=a.dry_run)


def run(a: argparse.Namespace) -> int:
    _check_args(a)
    if a.sim is None:
        a.sim = "full"
    robots_given, a.robots = a.robots, a.robots or DRY_RUN_ROBOTS
    if getattr(a, "cameras", None):
        _long_floor(a)
    sc = resolve(scenario_options(a))
    if getattr(a, "cameras", None):
        _world_cameras(a, sc)
    if not a.dry_run and robots_given is not None and robots_given != sc.n:
        raise UsageError(f"--robots {robots_given}: on hardware the team is the robots of "
                         f"{sc.fleet.source} ({sc.n}): leave --robots out, or give a fleet "
                         "file of the robots to fly")
    if a.agents is not None and a.agents > sc.n:
        raise UsageError(f"--agents {a.agents}: expected at most one agent a robot ({sc.n} "
                         "robots)")
    if a.hosts is not None:
        from nxtform.agents.hosts import load_hosts

        a.hosts_config = load_hosts(a.hosts, sc.fleet)  # bad input before anything starts
    warn_if_infeasible(sc, V_MAX_M_S if a.max_speed is None else min(V_MAX_M_S, a.max_speed))
    if not a.dry_run or a.sim == "full":
        # Bad input fails first: the calibrations read, the view's port bound and the video
        # opened before a world is launched or a run folder made.
        from nxtform.runtime.run_inputs import open_inputs

        inputs = open_inputs(a, sc.names)
        launch = None
        try:
            launch = _launch_world(a, sc)
            # The rest of the whole loop's modules (SciPy, nxt-python, ...) load while the
            # world process starts up on the other core.
            from nxtform.runtime.whole_loop import run_whole_loop
        except BaseException:
            inputs.close()
            if launch is not None:
                launch.stop()
            raise
        return run_whole_loop(a, sc, launch, inputs)
    from nxtform.commands._sim_direct import run_direct  # the only place that builds hw_mock

    return run_direct(a, sc)


def _launch_world(a: argparse.Namespace, sc: Scenario) -> WorldLaunch | None:
    """Start the dry run's world process now (its run folder chosen here), or None: hardware,
    or a running world named by NXTFORM_WORLD."""
    if not a.dry_run or os.environ.get(ENV_WORLD):
        return None
    a.out = a.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    return launch_world(sc.for_world(), a.out, a.camera,
                        extra_args=held_world_args() if a.fast else ())



def _long_floor(a: argparse.Namespace) -> None:
    """`--cameras N`: the run's arena file, --arena's N times as long along x (its walls and
    obstacles kept), with reference markers along both long edges; --arena becomes it."""
    import dataclasses

    import yaml

    from nxtform.config import load_arena
    from nxtform.vision.fusion_floor import edge_markers

    base = load_arena(a.arena)  # bad input named as --arena's
    a.out = a.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    a.out.mkdir(parents=True, exist_ok=True)
    doc = yaml.safe_load(a.arena.read_text(encoding="utf-8"))
    x1 = base.x_min + a.cameras * (base.x_max - base.x_min)
    doc["bounds"] = {"min": [base.x_min, base.y_min], "max": [x1, base.y_max]}
    long = dataclasses.replace(base, x_max=x1)
    doc["reference_markers"] = [{"marker_id": m.marker_id, "centre": [m.x, m.y],
                                 "size_m": m.size_m} for m in edge_markers(long)]
    path = a.out / "arena.yaml"
    path.write_text(f"# {a.arena} made {a.cameras} times as long for --cameras "
                    f"{a.cameras}\n" + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    a.arena = path


def _world_cameras(a: argparse.Namespace, sc: Scenario) -> None:
    """`--cameras N`: N of the dry run's default cameras in a row over the floor, each's
    calibration in the run folder, listed in its cameras.json for the world to draw."""
    from nxtform.scenario.world_file_cameras import WorldCamera, write_world_cameras
    from nxtform.vision.fusion_floor import row_of_cameras

    cams = []
    for k, calib in enumerate(row_of_cameras(sc.arena, a.cameras), start=1):
        path = a.out / f"camera-{k}.yaml"
        calib.save(path)
        cams.append(WorldCamera(f"cam-{k}", path))
    write_world_cameras(a.out, cams)
