"""`nxtform world`: a world started by hand from fly's options, flown with NXTFORM_WORLD."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import finish, wait_for

from nxtform.scenario.resolve import ScenarioOptions, resolve
from nxtform.scenario.wire import read_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_a_world_started_by_hand_is_the_scenario_fly_would_fly_and_ends_on_ctrl_c(tmp_path):
    run_dir = tmp_path / "world"
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    world = subprocess.Popen(
        [sys.executable, "-m", "nxtform", "world", "--robots", "3", "--seed", "5",
         "--run-dir", str(run_dir)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: (run_dir / "world.json").exists(), timeout=60.0), \
            world.stderr.read() if world.poll() is not None else "no world.json"
        # the same robots, start poses and seed as `fly --dry-run --robots 3 --seed 5`
        sc = read_scenario(run_dir / "scenario.json")
        expected = resolve(ScenarioOptions(robots=3, seed=5))
        assert sc.fleet.names() == expected.names and sc.seed == 5
        assert (sc.start_poses == expected.start_poses()).all()
        out = tmp_path / "run"
        code, err = finish(subprocess.Popen(
            [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--robots", "3",
             "--duration", "2", "--quiet", "--out", str(out),
             "--motors", str(tmp_path / "none.yaml")],
            cwd=ROOT, env={**env, "NXTFORM_WORLD": str(run_dir / "world.json")},
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), 60)
        assert code == 0, err[-2000:]
        assert json.loads((out / "summary.json").read_text())["status"] == "completed"
        world.send_signal(signal.SIGINT)  # Ctrl-C: the world ends and removes its world.json
        t_end = time.monotonic() + 15
        while world.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert world.returncode == 0
        assert not (run_dir / "world.json").exists()
    finally:
        if world.poll() is None:
            world.kill()
        world.communicate()
