"""A world process that does not come up is named for what happened to it: it hung (and its
threads' stacks are in its log) or it ended (with its exit code or the signal that killed it)."""

from __future__ import annotations

import faulthandler
import os
import signal
import threading
from pathlib import Path

import pytest

from nxtform.simlink.world import WorldLaunch, innermost_frames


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
                          f"(pid {launch.proc.pid}, used "), msg
    used = float(msg.split(", used ")[1].split(" s of CPU")[0])
    assert 0 < used < 3, msg  # what it used of its 3 s: starved or busy
    assert "; load average " in msg, msg
    assert launch.proc.poll() is not None  # stopped
    log = (tmp_path / "w" / "world.log").read_text()
    # faulthandler's dump: the main thread was reading the scenario, and the message says where
    assert "Current thread" in log or "Thread 0x" in log, log
    assert "read_scenario" in log, log
    assert " in _read_json" in msg.split("world.log): ")[1], msg


def test_the_innermost_frames_of_each_thread_are_read_off_a_dump():
    def inner() -> str:
        r, w = os.pipe()
        try:
            faulthandler.dump_traceback(w, all_threads=True)
            os.close(w)
            w = -1
            return os.read(r, 1 << 16).decode()
        finally:
            os.close(r)
            if w >= 0:
                os.close(w)

    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        dump = inner()
    finally:
        stop.set()
        t.join(5)
    where = innermost_frames(dump, depth=2)
    assert len(where) >= 2, dump
    here = [w for w in where if "test_world_launch.py" in w]
    assert here and here[0].split(" < ")[0].endswith("in inner"), where
    assert any(w.startswith("threading.py:") and " in wait" in w for w in where), where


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
