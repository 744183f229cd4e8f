"""Every way a whole-loop run ends leaves every motor stopped, as the mock bricks saw it.

One simulated world (`python -m hw_mock`, its own process) serves all tests of this module;
nxtform flies against it through `NXTFORM_WORLD`, as it would against hardware, and the world's
control socket tells what its bricks applied last and what power its motors have. An explicit
stop is a brake (SETOUTPUTSTATE with the BRAKE bit, power 0) on both motors of every robot; a
SIGKILLed nxtform sends nothing, and the bricks' lease must coast the motors within 0.5 s
(every motor unpowered, or powered below its own deadband: standing still, as a real NXT motor
does at such a power, where no tacho limit can end it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import finish, slack, start_test_world

from hw_mock.firmware import BRAKE
from nxtform.simlink.world import WorldInfo, stop_world, world_request

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("world")
    proc, info = start_test_world(run_dir, robots=4, seed=1)
    try:
        yield info, run_dir / "world.json"
    finally:
        stop_world(proc)


def fly(world, out: Path, duration: float, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "NXTFORM_WORLD": str(world[1])}
    return subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--formation", "wedge", "--dry-run", "--sim",
         "full", "--robots", "4", "--duration", str(duration), "--seed", "1", "--quiet",
         "--out", str(out), *extra],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def wait_flying(proc: subprocess.Popen, out: Path, seconds: float = 1.0,
                timeout_s: float = 40.0) -> None:
    """Until telemetry shows `seconds` of flight (4 robots, 30 rows of them a second)."""
    t_end = time.monotonic() + timeout_s
    csv = out / "telemetry.csv"
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        if csv.exists() and csv.read_text().count("\n") > 1 + 4 * 30 * seconds:
            return
        time.sleep(0.05)
    raise AssertionError("nxtform did not start flying")


# How long brakes written as nxtform ended may take to land in the world (wall time): the
# modelled Bluetooth latency is about 30 ms; a loaded machine's brick threads are slower.
BRAKE_LAND_S = 2.0


def all_braked(s: dict) -> bool:
    return all(st["power"] == 0 and st["mode"] & BRAKE
               for name in s["names"] for st in s["last_set"][name].values())


def assert_all_braked(info: WorldInfo, land_s: float = BRAKE_LAND_S) -> dict:
    """Both motors of every robot: last command a brake at power 0, and no power in the world.
    The brakes written as nxtform ended are still on their way (the world's Bluetooth model,
    and its bricks' threads on a loaded machine): they are given `land_s` of wall time."""
    t_end = time.monotonic() + land_s
    s = world_request(info, {"cmd": "status"})
    while not all_braked(s) and time.monotonic() < t_end:
        time.sleep(0.02)
        s = world_request(info, {"cmd": "status"})
    for name in s["names"]:
        ports = s["last_set"][name]
        assert set(ports) == {"B", "C"}, (name, ports)
        for port, st in ports.items():
            assert st["power"] == 0 and st["mode"] & BRAKE, (name, port, st)
    assert np.all(np.asarray(s["power"]) == 0), s["power"]
    return s


def motors_running(info: WorldInfo) -> bool:
    return bool(np.any(np.asarray(world_request(info, {"cmd": "status"})["power"]) != 0))


def motors_driving(info: WorldInfo) -> bool:
    """Any motor powered above its own deadband (one below it stands still under power)."""
    return bool(np.any(world_request(info, {"cmd": "status"})["driving"]))


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_normal_end_brakes_every_motor(world, tmp_path):
    out = tmp_path / "run"
    code, err = finish(fly(world, out, 3.0), 60)
    assert code == 0, err[-2000:]
    s = summary(out)
    # it flew (a real-time run: a loaded machine skips slots, so no more than a third of them
    # is asked for), and then every motor was braked
    assert s["status"] == "completed" and s["ticks"] >= 30
    assert all(link["sent"] > 20 for link in s["links"].values())
    assert_all_braked(world[0])


@pytest.mark.parametrize(("sig", "code", "status"), [
    (signal.SIGINT, 130, "interrupted"),
    (signal.SIGTERM, 0, "stopped by SIGTERM"),
])
def test_signal_brakes_every_motor(world, tmp_path, sig, code, status):
    out = tmp_path / "run"
    proc = fly(world, out, 30.0)
    try:
        wait_flying(proc, out)
        assert motors_running(world[0])
        t_sig = time.monotonic()
        proc.send_signal(sig)
        # the run's end (its telemetry, run.mcap and figure written) on a loaded machine
        # too (a run of this file overran 20 s beside three sweeps); the brakes are timed below
        got, err = finish(proc, 20.0 * slack())
        assert time.monotonic() - t_sig < 10.0 * slack()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert got == code, err[-2000:]
    assert summary(out)["status"] == status
    s = assert_all_braked(world[0])
    # the brakes went out as the signal came, not at the end of the 30 s mission
    for ports in s["last_set"].values():
        for st in ports.values():
            assert st["t_applied"] - t_sig < 3.0


def test_exception_in_the_tick_brakes_every_motor(world, tmp_path, monkeypatch):
    from nxtform.cli import main
    from nxtform.runtime import flight

    out = tmp_path / "run"
    original = flight.Flight.tick
    calls = {"n": 0}

    def tick(self, t):
        calls["n"] += 1
        if calls["n"] == 15:  # half a second in: the robots driving, the watchdog quiet
            raise RuntimeError("injected fault")
        return original(self, t)

    monkeypatch.setattr(flight.Flight, "tick", tick)
    monkeypatch.setenv("NXTFORM_WORLD", str(world[1]))
    monkeypatch.chdir(ROOT)
    with pytest.raises(RuntimeError, match="injected fault"):
        main(["fly", "--formation", "wedge", "--dry-run", "--sim", "full", "--robots", "4",
              "--duration", "20", "--quiet", "--out", str(out)])
    assert summary(out)["status"] == "failed: RuntimeError: injected fault"
    assert_all_braked(world[0])
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # pytest's own thread left as it was


def test_camera_silence_stops_every_robot_and_ends_the_run(world, tmp_path):
    info = world[0]
    out = tmp_path / "run"
    proc = fly(world, out, 30.0)
    try:
        wait_flying(proc, out)
        assert motors_running(info)
        t_off = time.monotonic()
        world_request(info, {"cmd": "camera", "on": False})
        code, err = finish(proc, 20.0 * slack())
    finally:
        world_request(info, {"cmd": "camera", "on": True})
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 1, err[-2000:]
    s = summary(out)
    assert s["status"] == "stopped: the camera gave no frame for 0.5 s"
    assert "camera gave no frame" in err
    w = assert_all_braked(info)
    braked_at = max(st["t_applied"] for ports in w["last_set"].values() for st in ports.values())
    assert 0.45 < braked_at - t_off < 1.0 * slack()  # 0.5 s of silence, then the brakes


def test_sigkill_leaves_the_lease_to_stop_every_motor_within_half_a_second(world, tmp_path):
    info = world[0]
    out = tmp_path / "run"
    proc = fly(world, out, 30.0)
    try:
        wait_flying(proc, out, seconds=2.0)
        assert motors_driving(info)
        proc.kill()
        t_kill = time.monotonic()
        idle_at = None
        while time.monotonic() < t_kill + 3.0:
            if not motors_driving(info):
                idle_at = time.monotonic()
                break
            time.sleep(0.01)
    finally:
        proc.kill()
        proc.communicate()
    assert idle_at is not None, "motors still powered 3 s after SIGKILL"
    print(f"SIGKILL -> every motor idle: {idle_at - t_kill:.3f} s")
    assert idle_at - t_kill < 0.5 * slack()
    # nobody braked them: the last commands were ordinary ones that the lease ran out on
    s = world_request(info, {"cmd": "status"})
    assert any(st["power"] != 0 for ports in s["last_set"].values() for st in ports.values())
    assert not np.any(s["driving"])


def test_world_outlives_a_killed_controller(world, tmp_path):
    """After the SIGKILL above (or any run), the world still answers and still draws frames."""
    info = world[0]
    f0 = world_request(info, {"cmd": "status"})["frames"]
    time.sleep(0.2)
    assert world_request(info, {"cmd": "status"})["frames"] > f0



def test_bad_motors_file_fails_before_the_world_is_launched(tmp_path):
    """fly reads its files (and binds its view) before it launches a dry run's world: a motors
    file that does not load is one line and exit 2, with no world process started (an
    orphaned one would linger for 10 s after its parent) and no run folder made."""
    bad = tmp_path / "motors.yaml"
    bad.write_text("motors: [not, closed\n")
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--duration", "2",
         "--quiet", "--out", str(out), "--motors", str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and str(bad) in err[0], r.stderr
    world_pids = [int(line.split()[0]) for line in subprocess.run(
        ["pgrep", "-af", f"hw_mock.*{out}"], capture_output=True, text=True).stdout.splitlines()]
    assert world_pids == []
    assert not out.exists()
