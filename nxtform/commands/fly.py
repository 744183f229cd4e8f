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

from nxtform.control.reference import PATH_KINDS
from nxtform.control.tracking import CONTROLLERS
from nxtform.errors import ConfigError, UsageError
from nxtform.nominal import V_MAX_M_S
from nxtform.scenario.resolve import ScenarioOptions, resolve, warn_if_infeasible
from nxtform.scenario.scenario import Scenario
from nxtform.simlink.world import ENV_WORLD, WorldLaunch, held_world_args, launch_world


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
                           "holds the world's clock (the same pipeline, about 3-4x real time "
                           "for 4 robots on 2 cores; the same result every run)")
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


def scenario_options(a: argparse.Namespace) -> ScenarioOptions:
    """What the command's options say is flown."""
    return ScenarioOptions(formation=a.formation, robots=a.robots, path=a.path,
                           duration_s=a.duration, seed=a.seed, fleet=a.fleet, arena=a.arena,
                           formations=a.formations, mission=a.mission, dry_run=a.dry_run)


def run(a: argparse.Namespace) -> int:
    _check_args(a)
    if a.sim is None:
        a.sim = "full"
    if a.fast and not a.dry_run:
        raise ConfigError("--fast: simulated time needs --dry-run (hardware runs in real time)")
    sc = resolve(scenario_options(a))
    warn_if_infeasible(sc, V_MAX_M_S)
    if not a.dry_run or a.sim == "full":
        launch = _launch_world(a, sc)
        try:
            # The whole loop's modules (OpenCV, SciPy, nxt-python, ...) load while the world
            # process starts up on the other core.
            from nxtform.runtime.whole_loop import run_whole_loop
        except BaseException:
            if launch is not None:
                launch.stop()
            raise
        return run_whole_loop(a, sc, launch)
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

