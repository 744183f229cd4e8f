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

from nxtform.commands.fly import scenario_options
from nxtform.control.reference import PATH_KINDS
from nxtform.scenario.resolve import resolve
from nxtform.scenario.wire import SCENARIO_FILE, write_scenario
from nxtform.simlink.world import world_args


def register(sub: Any) -> None:
    p = sub.add_parser("world", help="run the simulated world on its own (robots, mock bricks, "
                                     "camera) for a dry run flown with NXTFORM_WORLD")
    p.add_argument("--formation", default="wedge", help="robots start near its slots")
    p.add_argument("--robots", type=int, default=4, help="team size")
    p.add_argument("--path", default="circle", help=f"{'|'.join(PATH_KINDS)} or a YAML file")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulated world")
    p.add_argument("--mission", type=Path, default=None,
                   help="mission YAML: its arena, team, path and formation")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"))
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"))
    p.add_argument("--formations", type=Path, default=Path("configs/formations.yaml"))
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   help="the camera calibration the synthetic camera draws with")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="where scenario.json and world.json go (default runs/world-<time>)")
    p.set_defaults(func=run, duration=60.0, dry_run=True)


def run(a: argparse.Namespace) -> int:
    sc = resolve(scenario_options(a))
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
