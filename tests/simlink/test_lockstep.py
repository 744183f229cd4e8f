"""`--fast` on the whole loop: the world process in lockstep with nxtform (simulated time).

The clock alone differs from the real-time dry run: frames are still drawn by the world's
camera and read from pixels by the tracker, commands still go through nxt-python to the mock
bricks on ptys. These tests check the held clock itself (time stands still while held and moves
by exactly what is asked), the barrier (a command written during a tick is applied at the held
time plus the modelled computing delay and the Bluetooth model, whatever the scheduling), whole
runs on held time (the wedge, a mission whose events the world process acts out), and the
hand-over: a controller killed while holding the clock leaves a world that runs free again,
whose bricks' leases stop every motor.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import BUSY, finish, slack, start_test_world, wait_for

from hw_mock.bt_timing import BtTiming
from hw_mock.clock import WorldClock
from nxtform.config import load_fleet
from nxtform.drive.nxt_link import LinkSet, NxtLink, devfile_connector
from nxtform.simlink.client import JsonLinesClient
from nxtform.simlink.lockstep import (
    HANDOVER_S,
    LockstepClock,
    LockstepFrames,
    world_clock_offset_ns,
)
from nxtform.simlink.world import stop_world, world_request
from nxtform.timebase import NS_PER_S, ns_to_s
from nxtform.vision.frame_bus import FrameBusReader

ROOT = Path(__file__).resolve().parents[2]
HOUR_S = 3600


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("world")
    proc, info = start_test_world(run_dir, robots=2, seed=2)
    try:
        yield info, run_dir / "world.json"
    finally:
        stop_world(proc)


def test_world_clock_holds_still_and_runs_on_from_where_it_was_left():
    clock = WorldClock()
    t_held = clock.hold()
    time.sleep(0.02)
    assert clock.now_ns() == t_held and clock.held
    clock.set_ns(t_held + 5 * NS_PER_S)  # lockstep ran ahead of the wall
    clock.set_ns(t_held + NS_PER_S)  # never backwards
    assert clock.now_ns() == t_held + 5 * NS_PER_S
    t_free = clock.release()
    assert not clock.held and abs(t_free - (t_held + 5 * NS_PER_S)) < 10_000_000
    time.sleep(0.02)
    assert clock.now_ns() > t_free + 15_000_000


def test_held_world_moves_only_when_advanced_and_applies_commands_at_the_modelled_time(world):
    info, _ = world
    fleet = load_fleet(ROOT / "configs/fleet.yaml")
    robot = fleet.robots[0]
    offset = world_clock_offset_ns(info.control)
    clock = LockstepClock(info.control, offset_ns=offset)
    links = LinkSet([NxtLink(robot, connect=devfile_connector(info.bricks[robot.brick.address]),
                             lease_s=0.25, clock_ns=clock.now_ns)]).start()
    clock.links = links
    frames = LockstepFrames(FrameBusReader(info.shm), clock)
    try:
        t_end = time.monotonic() + 10.0
        while not links.up_mask().all():
            assert time.monotonic() < t_end, links.links[0].last_error
            time.sleep(0.02)
        t0_ns = clock.take()
        t0 = ns_to_s(t0_ns)
        st0 = world_request(info, {"cmd": "status"})
        time.sleep(0.3)  # wall time passes; world time does not
        st1 = world_request(info, {"cmd": "status"})
        assert st1["lockstep"] and st1["t_ns"] == st0["t_ns"] == t0_ns
        assert st1["frames"] == st0["frames"]

        # a command handed over while the clock is held
        links.command(np.array([[40.0, -40.0]]))
        clock.sleep_until_ns(t0_ns + NS_PER_S // 10)
        st = world_request(info, {"cmd": "status"})
        assert st["t_ns"] == t0_ns + NS_PER_S // 10  # exactly where it was asked to go
        applied = [p["t_applied"] for p in st["last_set"][robot.name].values()]
        tm = BtTiming()
        host = clock.modelled_delay_s
        # the first command anchors both leases: 0x21 + SETOUTPUTSTATE per motor, 4 telegrams
        assert min(applied) >= t0 + host + tm.msg_cost_s + tm.latency_s - 1e-9
        assert max(applied) <= t0 + host + 4 * tm.msg_cost_s + tm.latency_s + 0.0011
        assert np.any(st["driving"][0])
        assert clock.barrier_timeouts == 0

        # one simulated second: 30 frames, read as pixels through the held-time reader
        frames.read(0.0)  # what was drawn before: taken, not counted
        n0 = st["frames"]
        got = []
        while clock.now() < t0 + 1.1:
            frame = frames.read(0.1)
            if frame is not None:
                got.append(frame.t_capture)
        assert 29 <= len(got) <= 31 and np.allclose(np.diff(got), 1 / 30)
        assert world_request(info, {"cmd": "status"})["frames"] - n0 == len(got)
    finally:
        links.stop_all()
        clock.release()
        links.close_all()
        frames.close()
    st = world_request(info, {"cmd": "status"})
    assert not st["lockstep"]
    assert all(p["power"] == 0 for p in st["last_set"][robot.name].values())  # braked


def test_meanwhile_runs_while_the_world_steps_and_the_reply_is_still_taken(world):
    """On held time `meanwhile` runs after the advance is asked for and before its reply is
    read: the world has already moved when it looks, and the clock stands where it was asked
    to go afterwards; an error in it still takes the reply (the protocol stays in step)."""
    info, _ = world
    clock = LockstepClock(info.control, offset_ns=world_clock_offset_ns(info.control))
    seen: list[int] = []

    def meanwhile() -> None:  # the world answers status only between requests: poll it
        t_end = time.monotonic() + 5.0
        while (t := int(world_request(info, {"cmd": "clock"})["t_ns"])) < t_to:
            assert time.monotonic() < t_end
            time.sleep(0.005)
        seen.append(t)

    try:
        t0 = clock.take()
        t_to = t0 + NS_PER_S // 5
        clock.sleep_until_ns(t_to, meanwhile)
        assert seen == [t_to] and clock.now_ns() == t_to

        def fails() -> None:
            raise RuntimeError("a writer failed")

        with pytest.raises(RuntimeError):
            clock.sleep_until_ns(t_to + NS_PER_S // 10, fails)
        assert clock.now_ns() == t_to + NS_PER_S // 10  # its reply was read all the same
        clock.sleep_until_ns(t_to + NS_PER_S // 5)
        assert clock.now_ns() == t_to + NS_PER_S // 5
    finally:
        clock.release()


def test_a_second_controller_cannot_take_a_held_clock(world):
    info, _ = world
    first = LockstepClock(info.control)
    first.take()
    try:
        with pytest.raises(RuntimeError, match="another controller holds the clock"):
            LockstepClock(info.control).take()
        with pytest.raises(RuntimeError, match="holds the world's clock"):
            world_clock_offset_ns(info.control)
    finally:
        first.release()
    assert not world_request(info, {"cmd": "status"})["lockstep"]


def test_a_silent_controller_loses_the_clock_after_its_handover_and_the_world_runs_free(world):
    """A controller that holds the clock and then says nothing for `handover_s` of wall time
    (stuck, not killed: its connection stays open) has the clock taken back; the world runs free
    from the held time, and the next controller can take it. nxtform asks for HANDOVER_S, long
    enough for a live controller on a loaded machine."""
    info, _ = world
    assert HANDOVER_S >= 10.0
    with JsonLinesClient(info.control, 5.0) as silent:
        t_held = int(silent.ask({"cmd": "lockstep", "handover_s": 0.5})["t_ns"])
        time.sleep(0.2)
        assert world_request(info, {"cmd": "status"})["lockstep"]
        assert wait_for(lambda: not world_request(info, {"cmd": "status"})["lockstep"], 5.0)
        t_free = int(world_request(info, {"cmd": "clock"})["t_ns"])
        assert t_free >= t_held
        time.sleep(0.05)
        assert int(world_request(info, {"cmd": "clock"})["t_ns"]) > t_free  # it runs
    nxt = LockstepClock(info.control)
    nxt.take()
    nxt.release()


def fly(args: list[str], out: Path, env_world: Path | None = None,
        extra_env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    if env_world is not None:
        env["NXTFORM_WORLD"] = str(env_world)
    env.update(extra_env or {})
    return subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--quiet",
         "--out", str(out), "--motors", str(out.parent / "no-motors.yaml"), *args],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow
def test_fast_dry_run_holds_the_wedge_through_pixels_and_ptys(tmp_path):
    out = tmp_path / "run"
    code, err = finish(fly(["--formation", "wedge", "--robots", "4", "--duration", "30",
                            "--seed", "1"], out), 180)
    assert code == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["mode"] == "fast" and s["sim"] == "full"
    assert s["metrics_from"] == "world truth"
    # on held time every tick is on its deadline and tracks a frame of its own
    assert s["ticks"] == 901 and s["deadline_misses"] == 0
    assert s["camera"]["frames_used"] >= s["ticks"] and s["camera"]["unseen_robot_ticks"] == 0
    # the tracker's safety net is counted in the summary; every robot is in view all along
    assert s["camera"]["net_misses"] == 0 and s["camera"]["net_rescues"] >= 0
    assert s["lockstep"]["barrier_timeouts"] == 0
    # on held time the stepper takes every point of the truth grid: the rate it says is that
    world = json.loads((out / "world_summary.json").read_text())
    assert world["truth_grid_hz"] == 100.0 and world["truth_hz"] == pytest.approx(100.0, abs=0.1)
    assert s["formation_rms_m"] < 0.03 and s["settled"]
    assert s["collisions"] == 0 and s["min_pair_distance_m"] > 0.18
    for name, link in s["links"].items():
        assert link["sent"] >= s["ticks"] - 1 and link["errors"] == 0, (name, link)
        assert link["lease_supported"], name
    # phased to the camera on held time too: each tick takes its frame as it is published
    # (exposure end + drawing, 1 + 3 ms after capture), never a period late, and hands its
    # commands over the modelled computing time (6 ms) later
    assert s["latency_p50_ms"] == pytest.approx(10.0, abs=0.5)
    assert s["latency_p99_ms"] == pytest.approx(10.0, abs=0.5)
    # telemetry: every row has the world's true pose beside the tracker's, and they agree
    rows = [r.split(",") for r in (out / "telemetry.csv").read_text().splitlines()]
    head = rows[0]
    a = np.array([[float(r[head.index(c)]) for c in ("x", "y", "x_true", "y_true")]
                  for r in rows[1:]])
    assert len(a) == 4 * s["ticks"] and np.isfinite(a).all()
    err = np.hypot(a[:, 0] - a[:, 2], a[:, 1] - a[:, 3])
    assert np.percentile(err, 95) < 0.003


def fly_twice_beside_busy_processes(tmp_path: Path, args: list[str], timeout_s: float
                                    ) -> list[Path]:
    """Fly `args` on held time twice, the first run beside two busy processes (`BUSY`, one a
    core), the second on its own; both complete and give the same truth.csv and telemetry.csv,
    byte for byte. Their output folders."""
    outs = [tmp_path / "a", tmp_path / "b"]
    busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    try:
        for k, out in enumerate(outs):
            if k == 1:
                for b in busy:
                    b.kill()
                    b.wait()
            code, err = finish(fly(args, out), timeout_s)
            assert code == 0, err[-3000:]
    finally:
        for b in busy:
            b.kill()
            b.wait()
    for name in ("truth.csv", "telemetry.csv"):
        a, b = ((out / name).read_bytes() for out in outs)
        assert len(a) > 1000 and a == b, name
    return outs


@pytest.mark.slow
def test_a_fast_run_is_the_same_every_time(tmp_path):
    """The world starts held at the same time, the links connect step by step with each
    request in before time moves, and the flight starts at the same held time: two runs of one
    scenario give the same true poses and telemetry, byte for byte, however the machine
    scheduled the two processes' threads (one of them runs beside two busy processes, one a
    core: a loaded machine once kept the links' threads from writing a tick's commands for
    0.5 s, and the world's bricks from reading them, and each then moved time on without them)."""
    outs = fly_twice_beside_busy_processes(
        tmp_path, ["--formation", "wedge", "--robots", "4", "--duration", "5", "--seed", "2"],
        120)
    s = json.loads((outs[0] / "summary.json").read_text())
    assert s["lockstep"]["setup_advances"] > 0  # the links did connect on held time
    assert s["lockstep"]["flush_timeouts"] == s["lockstep"]["barrier_timeouts"] == 0


@pytest.mark.slow
def test_a_mission_that_loses_and_restores_a_robot_is_the_same_every_time(tmp_path):
    """A lost robot's link drops and reconnects on its own thread, with back-off; on held time
    time moves only once every such link has its request in or waits to retry later, and a
    reply overdue has been given up on, so the reconnect falls at the same held times in every
    run (one of them beside two busy processes) and so does everything after it."""
    mission = tmp_path / "lose_restore.yaml"
    mission.write_text("name: lose_restore\nrobots: 4\nformation: wedge\nduration_s: 12\n"
                       "path: circle\nevents:\n  - {at_s: 3, lose: r3}\n"
                       "  - {at_s: 6, restore: r3}\n")
    outs = fly_twice_beside_busy_processes(tmp_path, ["--mission", str(mission), "--seed", "3"],
                                           180)
    s = json.loads((outs[0] / "summary.json").read_text())
    r3 = s["links"]["r3"]
    assert r3["errors"] >= 1 and r3["reconnects"] == 1 and r3["connect_failures"] >= 1, r3
    assert s["lockstep"]["flush_timeouts"] == s["lockstep"]["barrier_timeouts"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("start_s", ["0", "2444.2", "100000", "10000000"])
def test_fast_dry_run_completes_whatever_the_world_clock_started_at(tmp_path, start_s):
    """A world started at any time (a machine up for seconds or for months) flies on held time
    with one advance a tick, each bringing that tick's frame: frames are due on an integer
    grid that both processes read the same way."""
    out = tmp_path / "run"
    code, err = finish(fly(["--formation", "wedge", "--robots", "4", "--duration", "4",
                            "--seed", "1"], out,
                           extra_env={"NXTFORM_WORLD_CLOCK_START_S": start_s}), 120)
    assert code == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["mode"] == "fast"
    assert s["ticks"] == 121 and s["deadline_misses"] == 0
    assert s["camera"]["stale_ticks"] == 0 and s["camera"]["frames_used"] >= s["ticks"]
    # one advance a tick, plus the tracker's warm-up (9 frames) and the hand-back
    assert s["lockstep"]["advances"] <= s["ticks"] + 10
    assert s["lockstep"]["barrier_timeouts"] == 0
    assert s["formation_rms_m"] < 0.03 and s["collisions"] == 0
    # the world's clock did start there: its true poses are stamped on it
    t_first = float((out / "truth.csv").read_text().splitlines()[1].split(",")[0])
    assert float(start_s) <= t_first < float(start_s) + 30.0


def test_a_world_that_does_not_start_is_named_with_its_log_and_the_run_leaves_what_it_has(
        tmp_path):
    out = tmp_path / "run"
    proc = fly(["--duration", "2"], out, extra_env={"NXTFORM_WORLD_CLOCK_START_S": "-1"})
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr[-2000:]
    *_, last, where = stderr.strip().splitlines()  # the failure, then where the output is
    assert last.startswith("nxtform fly: failed: the simulated world did not start: ")
    assert where.startswith(f"nxtform fly: the run's output so far is in {out}/ ("), where
    assert "--clock-start-s" in last and "expected a time >= 0 s" in last  # the world's log
    # every file the run says it wrote is there, and it wrote what it had
    wrote = [ln for ln in stdout.splitlines() if ln.startswith("wrote ")]
    assert len(wrote) == 1
    named = [x.strip() for x in wrote[0].rsplit("/", 1)[1].split(",")]
    assert {"telemetry.csv", "summary.json", "world.log"} <= set(named), wrote
    assert all((out / x).exists() for x in named), wrote
    assert "trajectories.png" not in named
    assert (out / "telemetry.csv").read_text().startswith("t,robot,")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"].startswith("failed: the simulated world did not start")


def test_a_held_world_whose_camera_gives_nothing_ends_the_run_with_one_true_line(
        tmp_path, world):
    info, wfile = world
    # the ring holds a frame before the camera goes off (a fresh world may not have drawn one)
    assert wait_for(lambda: world_request(info, {"cmd": "status"})["frames"] >= 1, 10.0)
    world_request(info, {"cmd": "camera", "on": False})
    try:
        out = tmp_path / "run"
        proc = fly(["--duration", "2", "--robots", "2"], out, env_world=wfile)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        world_request(info, {"cmd": "camera", "on": True})
    assert proc.returncode == 1, stderr[-2000:]
    # (the ring still held the frame drawn last before the camera went off: it gave one)
    *_, last, where = stderr.strip().splitlines()  # the failure, then where the output is
    assert last == "nxtform fly: failed: the camera stopped giving frames while starting"
    assert where.startswith(f"nxtform fly: the run's output so far is in {out}/ ("), where
    wrote = next(ln for ln in stdout.splitlines() if ln.startswith("wrote "))
    named = [x.strip() for x in wrote.rsplit("/", 1)[1].split(",")]
    assert {"telemetry.csv", "summary.json"} <= set(named), named
    assert all((out / x).exists() for x in named)
    assert "world.log" not in named  # a world started by hand: its log is not here
    assert all((out / x).exists() for x in named)
    assert not world_request(info, {"cmd": "status"})["lockstep"]  # handed back


@pytest.mark.slow
def test_a_mission_on_held_time_is_acted_out_by_the_world_process(tmp_path):
    """loss_recovery: r3's brick is switched off and its marker covered at 20 s, both back at
    40 s. nxtform sees it only through pixels and a link that drops: the rest re-form."""
    out = tmp_path / "run"
    code, err = finish(fly(["--mission", str(ROOT / "configs/missions/loss_recovery.yaml"),
                            "--seed", "1"], out), 240)
    assert code == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["mission"] == "loss_recovery"
    assert s["collisions"] == 0
    r3 = s["links"]["r3"]
    assert r3["errors"] >= 1 and r3["reconnects"] == 1  # dropped at 20 s, back after 40 s
    assert all(s["links"][n]["errors"] == 0 for n in ("r1", "r2", "r4"))
    assert s["recovery_time_s"] and s["recovery_time_s"][0] is not None
    # r3 taken back after 40 s, the team settled with it before the end
    assert len(s["rejoin_time_s"]) == 1 and s["rejoin_time_s"][0] is not None
    # while lost r3 is out of the formation, not held by the safety filter (it was 21 s of 20)
    assert s["time_held_by_filter_s"]["r3"] < 5.0
    assert s["closest_to_slots_after_last_event_m"] < 0.05
    # the RMS split by state, on the true poses: r3 re-joining is off its slot, apart
    assert s["formation_rms_holding_m"] < s["formation_rms_m"] < s["formation_rms_off_slot_m"]
    # telemetry: r3 out of the formation while lost, in again after it came back
    rows = [r.split(",") for r in (out / "telemetry.csv").read_text().splitlines()]
    head = rows[0]
    col = {k: head.index(k) for k in ("t", "robot", "active")}
    act = {}
    for r in rows[1:]:
        if r[col["robot"]] == "r3":
            act[float(r[col["t"]])] = r[col["active"]] in ("1", "True", "true")
    assert all(a for t, a in act.items() if 5 < t < 19.9)
    assert not any(a for t, a in act.items() if 20.6 < t < 40.0)
    # back: reconnect (back-off at most 2 s), then seen and reachable for 1 s
    assert all(a for t, a in act.items() if t > 44)
    # the world: r3 stood still while its brick was off
    ts, xs = [], []
    for line in (out / "truth.csv").read_text().splitlines()[1:]:
        t, robot, x, y, _ = line.split(",")
        if robot == "r3":
            ts.append(float(t))
            xs.append((float(x), float(y)))
    ts, xy = np.array(ts) - ts[0], np.array(xs)
    lost = (ts > 21) & (ts < 39)
    assert np.ptp(xy[lost], axis=0).max() < 0.005


@pytest.mark.slow
def test_sigkill_on_held_time_hands_the_world_back_and_the_leases_stop_every_motor(tmp_path):
    run_dir = tmp_path / "world"
    # The world's clock an hour off this machine's: held time runs faster than the wall on a
    # quiet machine and slower on a loaded one (load 12: 2.0 s behind, where the test had
    # asked for its running ahead), so the offset the real-time flight below must read is
    # made large either way.
    start_s = time.monotonic() + HOUR_S
    wproc, info = start_test_world(run_dir, robots=4, seed=2,
                                   extra_args=("--clock-start-s", f"{start_s:.3f}"))
    out = tmp_path / "run"
    proc = fly(["--formation", "wedge", "--robots", "4", "--duration", "120", "--seed", "2"],
               out, env_world=run_dir / "world.json")
    try:
        t_end = time.monotonic() + 60
        csv = out / "telemetry.csv"
        while not (csv.exists() and csv.read_text().count("\n") > 1 + 4 * 180):
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() < t_end, "nxtform did not start flying"
            time.sleep(0.05)
        st = world_request(info, {"cmd": "status"})
        assert st["lockstep"] and np.any(st["driving"])
        proc.kill()
        t_kill = time.monotonic()
        idle_at = None
        while time.monotonic() < t_kill + 3.0:
            st = world_request(info, {"cmd": "status"})
            if not st["lockstep"] and not np.any(st["driving"]):
                idle_at = time.monotonic()
                break
            time.sleep(0.01)
        assert idle_at is not None, "motors still driven 3 s after SIGKILL"
        print(f"SIGKILL on held time -> world free and every motor idle: {idle_at - t_kill:.3f} s")
        assert idle_at - t_kill < 0.5 * slack()  # the world runs free: real time
        # nobody braked them: the lease ran out on ordinary commands
        assert any(p["power"] != 0 for ports in st["last_set"].values() for p in ports.values())
        assert "lockstep ended" in (run_dir / "world.log").read_text()
        # and the world goes on drawing frames on its own
        f0 = st["frames"]
        time.sleep(0.2)
        assert world_request(info, {"cmd": "status"})["frames"] > f0
        # its time runs on from where held time left it, an hour and the held flight's lead
        # or lag off the wall: a controller in real time reads that offset and flies it as
        # any world
        ahead = world_clock_offset_ns(info.control)
        assert abs(ahead - HOUR_S * NS_PER_S) < 60 * NS_PER_S, ahead
        rt = tmp_path / "realtime"
        env = {**os.environ, "NXTFORM_WORLD": str(run_dir / "world.json")}
        code, err = finish(subprocess.Popen(
            [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--formation", "wedge",
             "--robots", "4", "--duration", "3", "--quiet", "--out", str(rt)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), 60)
        assert code == 0, err[-2000:]
        s = json.loads((rt / "summary.json").read_text())
        assert s["status"] == "completed" and s["mode"] == "realtime"
        assert 0.0 < s["frame_age_at_tick_p50_ms"] < 30.0
        # real time on whatever the machine has left: a loaded 2-core machine (load 9) gave
        # 71 frames to 85 ticks; what is tested is that it flies the world handed back
        assert s["camera"]["frames_used"] >= 0.5 * s["ticks"]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
        stop_world(wproc)


@pytest.mark.slow
def test_a_mission_arena_surrounds_the_world_process_and_places_its_robots(tmp_path):
    """The world process takes the mission file's arena (posts) and path: contacts with the
    posts are counted there, one put down at 30 s among them, and the robots start where the
    in-process dry run puts them for the same seed."""
    text = (ROOT / "configs/missions/obstacles.yaml").read_text()
    mission = tmp_path / "obstacles.yaml"
    mission.write_text(text.replace("duration_s: 60", "duration_s: 33"))
    out = tmp_path / "full"
    code, err = finish(fly(["--mission", str(mission), "--seed", "4"], out), 240)
    assert code == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["collisions"] == 0
    assert s["obstacle_collisions"] == 0
    assert s["min_obstacle_clearance_m"] is not None and s["min_obstacle_clearance_m"] > 0.03
    assert s["closest_to_slots_after_last_event_m"] < 0.05
    # the same placement as the direct dry run (same seed, same drawing)
    direct = tmp_path / "direct"
    code, err = finish(subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--mission", str(mission), "--dry-run",
         "--sim", "direct", "--fast", "--quiet", "--seed", "4",
         "--out", str(direct)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True), 60)
    assert code == 0, err[-2000:]

    def first_true(folder: Path) -> np.ndarray:
        rows = [r.split(",") for r in (folder / "telemetry.csv").read_text().splitlines()]
        head = rows[0]
        cols = [head.index(c) for c in ("x_true", "y_true")]
        return np.array([[float(r[c]) for c in cols] for r in rows[1:] if r[0] == "0.0000"])

    assert np.allclose(first_true(out), first_true(direct), atol=1e-4)
