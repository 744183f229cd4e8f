"""`nxtform world`: start the simulated world by hand, for `NXTFORM_WORLD=... nxtform fly`.

Resolves the scenario as `fly --dry-run` does (the same options, the same start poses for the
same seed), writes it to `<run dir>/scenario.json` and runs `python -m hw_mock --scenario` on it
in the foreground until Ctrl-C. The world prints where its world.json is.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from nxtform.commands._inputs import HelpFormatter, count, output_folder
from nxtform.commands.fly import MAX_ROBOTS, scenario_options
from nxtform.control.reference import PATH_KINDS
from nxtform.scenario.resolve import resolve
from nxtform.scenario.wire import SCENARIO_FILE, write_scenario
from nxtform.simlink.world import world_args
from nxtform.vision.calibration import CameraCalibration

EPILOG = """\
examples:
  nxtform world                                     4 robots near a wedge, seed 1
  nxtform world --mission configs/missions/loss_recovery.yaml --run-dir runs/world-loss
  NXTFORM_WORLD=runs/world-loss/world.json nxtform fly --dry-run --fast \\
      --mission configs/missions/loss_recovery.yaml
"""


def register(sub: Any) -> None:
    p = sub.add_parser("world", help="run the simulated world on its own (robots, mock bricks, "
                                     "camera) for a dry run flown with NXTFORM_WORLD",
                       description=__doc__, epilog=EPILOG, formatter_class=HelpFormatter)
    p.add_argument("--formation", default="wedge", help="robots start near its slots")
    p.add_argument("--robots", type=count("robots", 1, MAX_ROBOTS), default=4, metavar="N",
                   help="team size: the first N robots of --fleet, mock robots like them "
                        "beyond it")
    p.add_argument("--path", default="circle",
                   help=f"reference path: {'|'.join(PATH_KINDS)} or a path YAML file")
    p.add_argument("--seed", type=count("a seed", 0), default=1, metavar="K",
                   help="seed of the simulated world: start poses, motors, noise")
    p.add_argument("--mission", type=Path, default=None, metavar="FILE",
                   help="mission YAML: its arena, team, path and formation (default: none)")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="the robots: markers, wheels (mock bricks stand in for theirs)")
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"), metavar="FILE",
                   help="the arena: size, walls, obstacles, reference markers")
    p.add_argument("--formations", type=Path, default=Path("configs/formations.yaml"),
                   metavar="FILE", help="the formations by name")
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   metavar="FILE", help="the camera calibration the synthetic camera draws with")
    p.add_argument("--run-dir", type=Path, default=None, metavar="DIR",
                   help="where scenario.json and world.json go (default: "
                        "runs/world-<date>-<time>)")
    p.set_defaults(func=run, duration=60.0, dry_run=True)


def run(a: argparse.Namespace) -> int:
    if a.run_dir is not None:
        output_folder(a.run_dir, "--run-dir")
    sc = resolve(scenario_options(a))
    CameraCalibration.load(a.camera)  # here, not as the world process's traceback
    run_dir: Path = a.run_dir or Path("runs") / time.strftime("world-%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario(run_dir / SCENARIO_FILE, sc.for_world())
    print(f"nxtform world: {sc.n} robots ({', '.join(sc.names)}), seed {sc.seed}, scenario "
          f"{scenario_file}", file=sys.stderr, flush=True)
    cmd = [sys.executable, "-m", "hw_mock", *world_args(scenario_file, a.camera),
           "--run-dir", str(run_dir)]
    proc = subprocess.Popen(cmd, env=os.environ.copy())
    # SIGTERM to this process ends the world the same way; Ctrl-C on a terminal reaches both
    previous = signal.signal(signal.SIGTERM, lambda *_: proc.send_signal(signal.SIGTERM))
    try:
        return proc.wait()
    except KeyboardInterrupt:  # a SIGINT sent to this process alone is passed on
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait(5.0)
    finally:
        signal.signal(signal.SIGTERM, previous)
