"""Start, stop and ask a simulated world process (`python -m hw_mock --scenario FILE`).

The world is a separate process and a separate package: nxtform starts it as a user would, with
a scenario file on its command line, waits for the world.json it writes, and from then on
reaches it only through the devices that file names and its control socket.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nxtform.scenario.wire import (
    SCENARIO_FILE,
    WORLD_FILE,
    WorldInfo,
    WorldScenario,
    write_scenario,
)
from nxtform.simlink.client import JsonLinesClient, WorldLinkError

__all__ = ["WorldInfo", "WorldLinkError", "spawn_world", "start_world", "stop_world",
           "world_args", "world_request"]


def world_request(info: WorldInfo, req: dict[str, Any], timeout_s: float = 5.0
                  ) -> dict[str, Any]:
    """Send one request to a running world's control socket and return its reply."""
    with JsonLinesClient(info.control, timeout_s) as client:
        return client.ask(req)


def world_args(scenario_file: Path, camera: Path) -> list[str]:
    """The world process's options for a scenario file (absolute paths: it may run
    elsewhere)."""
    return ["--scenario", str(scenario_file.resolve()), "--camera", str(camera.resolve())]


def start_world(ws: WorldScenario, run_dir: Path, camera: Path, *, linger_s: float = 10.0,
                extra_args: Sequence[str] = ()) -> tuple[subprocess.Popen[bytes], WorldInfo]:
    """Write what the world needs of a scenario (`Scenario.for_world()`, or a calibration's
    own set-up) to run_dir/scenario.json and start a world on it."""
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario(run_dir / SCENARIO_FILE, ws)
    return spawn_world([*world_args(scenario_file, camera), *extra_args], run_dir,
                       linger_s=linger_s)


def spawn_world(args: Sequence[str], run_dir: Path, timeout_s: float = 60.0,
                linger_s: float = 10.0) -> tuple[subprocess.Popen[bytes], WorldInfo]:
    """Start `python -m hw_mock ARGS` (ARGS has `--scenario FILE`) in its own session (Ctrl-C on
    the terminal does not reach it; its parent stops it), wait for its world.json; the log goes
    to run_dir/world.log. RuntimeError, with the log's last lines, if it does not start."""
    run_dir.mkdir(parents=True, exist_ok=True)
    wfile = run_dir / WORLD_FILE
    with contextlib.suppress(FileNotFoundError):
        wfile.unlink()
    with (run_dir / "world.log").open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hw_mock", *args, "--run-dir", str(run_dir),
             "--parent-pid", str(os.getpid()), "--linger-s", str(linger_s)],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    t_end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < t_end:
            if wfile.exists():
                with contextlib.suppress(ValueError):  # written atomically; read once whole
                    return proc, WorldInfo.load(wfile)
            if proc.poll() is not None:
                break
            time.sleep(0.05)
    except BaseException:  # Ctrl-C while waiting: the world goes too
        stop_world(proc)
        raise
    stop_world(proc)
    tail = (run_dir / "world.log").read_text(errors="replace").strip().splitlines()[-5:]
    raise RuntimeError("the simulated world did not start: " + " | ".join(tail))


def stop_world(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    """SIGTERM, wait, then SIGKILL; always reaps."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
