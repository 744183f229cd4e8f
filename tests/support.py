"""Small helpers shared by the tests: bounded waiting, and ending a subprocess cleanly."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable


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
