"""A world process that does not come up is named for what happened to it: it hung (and its
threads' stacks are in its log) or it ended (with its exit code or the signal that killed it)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest

from nxtform.simlink.world import WorldLaunch


def stalled_scenario(tmp_path: Path) -> Path:
    """A scenario file whose reading never ends (a FIFO nobody writes: a stalled share)."""
    fifo = tmp_path / "scenario.json"
    os.mkfifo(fifo)
    return fifo


def test_a_world_that_hangs_is_said_to_have_hung_and_its_log_says_where(tmp_path):
    launch = WorldLaunch.start(["--scenario", str(stalled_scenario(tmp_path))], tmp_path / "w")
    with pytest.raises(RuntimeError) as err:
        launch.ready(timeout_s=3.0)
    msg = str(err.value)
    assert msg.startswith("the simulated world did not start: it wrote no world.json in 3 s "
                          f"(pid {launch.proc.pid}; "), msg
    assert launch.proc.poll() is not None  # stopped
    log = (tmp_path / "w" / "world.log").read_text()
    # faulthandler's dump: the main thread was reading the scenario
    assert "Current thread" in log or "Thread 0x" in log, log
    assert "read_scenario" in log, log


def test_a_world_killed_while_starting_is_said_to_be_killed_by_that_signal(tmp_path):
    launch = WorldLaunch.start(["--scenario", str(stalled_scenario(tmp_path))], tmp_path / "w")
    killer = threading.Timer(1.0, lambda: os.kill(launch.proc.pid, signal.SIGKILL))
    killer.start()
    try:
        with pytest.raises(RuntimeError) as err:
            launch.ready(timeout_s=30.0)
    finally:
        killer.cancel()
    msg = str(err.value)
    assert msg.startswith("the simulated world did not start: it ended after "), msg
    assert ", killed by SIGKILL: its log is empty" in msg, msg


def test_a_world_that_fails_says_its_exit_code_and_its_last_words(tmp_path):
    launch = WorldLaunch.start(["--scenario", str(tmp_path / "missing.json")], tmp_path / "w")
    with pytest.raises(RuntimeError) as err:
        launch.ready(timeout_s=30.0)
    msg = str(err.value)
    assert ", exit code 2: python -m hw_mock: error: " in msg, msg
    assert "missing.json" in msg, msg
