"""Small helpers shared by the tests: bounded waiting, ending a subprocess cleanly, a busy
process for load, and the slack timing bounds take on an overloaded machine."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

# A process that takes a core at normal priority (nice 0, SCHED_OTHER), whatever the test
# process's own: the load the tests that fly beside busy processes mean, the same on every
# machine (`python -c BUSY`).
BUSY = ("import os\n"
        "try:\n"
        "    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
        "    os.setpriority(os.PRIO_PROCESS, 0, 0)\n"
        "except OSError:\n"
        "    pass\n"
        "while True:\n"
        "    pass\n")


def wait_for(cond: Callable[[], object], timeout: float = 5.0, step: float = 0.005) -> bool:
    """Poll `cond` until it is true or `timeout` seconds pass; its last value decides."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def finish(proc: subprocess.Popen, timeout_s: float = 20.0) -> tuple[int, str]:
    """Wait for a process started with stderr=PIPE (text); killed if it overruns. Returns its
    exit code and stderr."""
    try:
        _, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


def start_test_world(run_dir, robots: int, seed: int, *, linger_s: float = 5.0,
                     mission=None, extra_args=()):
    """A world process for the shipped fleet, arena and formations (`nxtform world`'s way:
    resolve the scenario, hand the world its scenario.json); returns (process, WorldInfo)."""
    from pathlib import Path

    from nxtform.scenario.resolve import ScenarioOptions, resolve
    from nxtform.simlink.world import start_world

    root = Path(__file__).resolve().parents[1]
    sc = resolve(ScenarioOptions(robots=robots, seed=seed, fleet=root / "configs/fleet.yaml",
                                 arena=root / "configs/arena.yaml",
                                 formations=root / "configs/formations.yaml", mission=mission))
    return start_world(sc.for_world(), run_dir, root / "calibration/camera.yaml", linger_s=linger_s,
                       extra_args=extra_args)


def cpu_pressure() -> float:
    """Share of the last 10 s in which some runnable task waited for a CPU (Linux PSI), %."""
    try:
        first = Path("/proc/pressure/cpu").read_text().splitlines()[0]
        return float(first.split()[1].split("=")[1])
    except (OSError, IndexError, ValueError):
        return 0.0


def slack() -> float:
    """1, or 2 when other jobs keep more work runnable than there are cores (CPU pressure over
    50 %): then whole processes stall for 100-360 ms and timing bounds are checked at twice
    their size (the test prints so)."""
    p = cpu_pressure()
    if p > 50.0:
        print(f"machine overloaded (CPU pressure {p:.0f} %): timing bounds x2")
        return 2.0
    return 1.0
