"""Start, stop and ask a simulated world process (`python -m hw_mock --scenario FILE`).

The world is a separate process and a separate package: nxtform starts it as a user would, with
a scenario file on its command line, waits for the world.json it writes, and from then on
reaches it only through the devices that file names and its control socket.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nxtform.scenario.wire import (
    ENV_CLOCK_START,
    SCENARIO_FILE,
    WORLD_FILE,
    WorldInfo,
    WorldScenario,
    write_scenario,
)
from nxtform.simlink.client import JsonLinesClient, WorldLinkError

__all__ = [
    "ENV_WORLD",
    "WorldInfo",
    "WorldLaunch",
    "WorldLinkError",
    "held_world_args",
    "launch_world",
    "spawn_world",
    "start_world",
    "stop_world",
    "world_args",
    "world_request",
]


def world_request(info: WorldInfo, req: dict[str, Any], timeout_s: float = 5.0
                  ) -> dict[str, Any]:
    """Send one request to a running world's control socket and return its reply."""
    with JsonLinesClient(info.control, timeout_s) as client:
        return client.ask(req)


def world_args(scenario_file: Path, camera: Path) -> list[str]:
    """The world process's options for a scenario file (absolute paths: it may run
    elsewhere)."""
    return ["--scenario", str(scenario_file.resolve()), "--camera", str(camera.resolve())]


# A running world for nxtform to use instead of starting one: the path of its world.json.
ENV_WORLD = "NXTFORM_WORLD"
# Where a held world's clock starts unless NXTFORM_WORLD_CLOCK_START_S says otherwise: every
# --fast run of a scenario starts at the same time, so its floats round the same way.
HELD_CLOCK_START_S = "0"
# How long a world that did not start is given to write its threads' stacks to its log.
STACKS_WAIT_S = 1.0


def held_world_args() -> list[str]:
    """The world's options for a --fast run: its clock held from the start (nothing moves
    before the controller takes it), at the same start time every run."""
    start = [] if os.environ.get(ENV_CLOCK_START) else ["--clock-start-s", HELD_CLOCK_START_S]
    return ["--held", *start]


def start_world(ws: WorldScenario, run_dir: Path, camera: Path, *, linger_s: float = 10.0,
                extra_args: Sequence[str] = ()) -> tuple[subprocess.Popen[bytes], WorldInfo]:
    """Write what the world needs of a scenario (`Scenario.for_world()`, or a calibration's
    own set-up) to run_dir/scenario.json and start a world on it."""
    launch = launch_world(ws, run_dir, camera, linger_s=linger_s, extra_args=extra_args)
    return launch.proc, launch.ready()


def launch_world(ws: WorldScenario, run_dir: Path, camera: Path, *, linger_s: float = 10.0,
                 extra_args: Sequence[str] = ()) -> WorldLaunch:
    """`start_world` without the wait: the world starts up while the caller gets on with its
    own start-up, then `ready()` waits for it."""
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario(run_dir / SCENARIO_FILE, ws)
    return WorldLaunch.start([*world_args(scenario_file, camera), *extra_args], run_dir,
                             linger_s=linger_s)


def spawn_world(args: Sequence[str], run_dir: Path, timeout_s: float = 60.0,
                linger_s: float = 10.0) -> tuple[subprocess.Popen[bytes], WorldInfo]:
    """Start `python -m hw_mock ARGS` (ARGS has `--scenario FILE`) and wait for its world.json
    (`WorldLaunch`)."""
    launch = WorldLaunch.start(args, run_dir, linger_s=linger_s)
    return launch.proc, launch.ready(timeout_s)


@dataclass
class WorldLaunch:
    """A world process started in its own session (Ctrl-C on the terminal does not reach it;
    its parent stops it), its log in run_dir/world.log, not yet known to be ready."""

    proc: subprocess.Popen[bytes]
    run_dir: Path

    @staticmethod
    def start(args: Sequence[str], run_dir: Path, linger_s: float = 10.0) -> WorldLaunch:
        run_dir.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            (run_dir / WORLD_FILE).unlink()
        with (run_dir / "world.log").open("wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-u", "-m", "hw_mock", *args, "--run-dir", str(run_dir),
                 "--parent-pid", str(os.getpid()), "--linger-s", str(linger_s)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        return WorldLaunch(proc, run_dir)

    def ready(self, timeout_s: float = 60.0) -> WorldInfo:
        """Wait for the world.json the world writes once it is up; RuntimeError, saying whether
        it ended (its exit code or signal) or hung (its threads' stacks asked into its log), with
        the log's last lines, if it ends or does not write it in time (it is stopped then)."""
        wfile = self.run_dir / WORLD_FILE
        t_start = time.monotonic()
        t_end = t_start + timeout_s
        try:
            while time.monotonic() < t_end:
                if wfile.exists():
                    with contextlib.suppress(ValueError):  # written atomically; read once whole
                        return WorldInfo.load(wfile)
                if self.proc.poll() is not None:
                    break
                time.sleep(0.02)
        except BaseException:  # Ctrl-C while waiting: the world goes too
            self.stop()
            raise
        code = self.proc.poll()
        log = self.run_dir / "world.log"
        if code is None:  # hung: where its threads were says more than its last lines
            cpu = _cpu_s(self.proc.pid)
            used = "" if cpu is None else f", used {cpu:.1f} s of CPU"
            how = (f"it wrote no {WORLD_FILE} in {timeout_s:g} s (pid {self.proc.pid}{used}; "
                   f"load average {_load_average()}; its threads' stacks are in world.log)")
            self._ask_for_stacks()
            self.stop()
            detail = innermost_frames(log.read_text(errors="replace")) or [
                "its log shows no stacks"]
        else:
            how = f"it ended after {time.monotonic() - t_start:.1f} s, {_exit_status(code)}"
            self.stop()
            detail = log.read_text(errors="replace").strip().splitlines()[-5:] or [
                "its log is empty"]
        raise RuntimeError(f"the simulated world did not start: {how}: " + " | ".join(detail))

    def _ask_for_stacks(self) -> None:
        """A hung world writes its threads' stacks to its log on SIGUSR1 (`hw_mock.__main__`)."""
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGUSR1)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(STACKS_WAIT_S)

    def stop(self) -> None:
        stop_world(self.proc)


def innermost_frames(log: str, depth: int = 3) -> list[str]:
    """Where each thread of a faulthandler dump in `log` was: its `depth` innermost frames, as
    "file:line in function < caller < ..." (the frames nearest the hang come first; the last
    lines of a stack only say how the thread got there)."""
    out: list[str] = []
    lines = log.splitlines()
    for i, line in enumerate(lines):
        if not line.endswith("(most recent call first):"):
            continue
        frames = []
        for f in lines[i + 1:i + 1 + depth]:
            m = re.match(r'\s*File "(.*)", line (\d+) in (.*)', f)
            if not m:
                break
            frames.append(f"{Path(m[1]).name}:{m[2]} in {m[3]}")
        if frames:
            out.append(" < ".join(frames))
    return out


def _cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) process `pid` has used, from /proc; None where there is none:
    a hung world that used little was starved of the CPU, one that used all of it was busy."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _load_average() -> str:
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def _exit_status(code: int) -> str:
    """"exit code N", or "killed by SIGNAME" (a Popen return code below 0)."""
    if code >= 0:
        return f"exit code {code}"
    try:
        return f"killed by {signal.Signals(-code).name}"
    except ValueError:
        return f"killed by signal {-code}"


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
