"""Mission events acted out by the world: lose, restore and add_obstacle.

In process: `apply_world_event` on a real World with real mock bricks on ptys. End to end: a
real world process (`python -m hw_mock`) through its control socket, seen as the controller sees
it: a lost robot's link goes (its pty path disappears, its motors lose power) and its marker
vanishes from the camera's frames, found by the real tracker; restored, both come back. Then
the forwarder that sends the events from the control loop without blocking it.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from support import start_test_world, wait_for

from hw_mock.brick import MockBrickFarm, make_world
from hw_mock.bt_timing import BtTiming
from hw_mock.world_events import apply_world_event
from nxtform.config import CircleObstacle, mock_fleet
from nxtform.scenario.mission import MissionEvent
from nxtform.scenario.wire import read_scenario
from nxtform.simlink.events import WorldEventForwarder, event_request
from nxtform.simlink.world import stop_world, world_request
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.frame_bus import FrameBusReader
from nxtform.vision.tracker import Tracker

ROOT = Path(__file__).resolve().parents[2]
PORT_B = 1


def set_out(port: int, power: int) -> bytes:
    """SETOUTPUTSTATE, no reply, motor on, running, no tacho limit: runs until told otherwise."""
    return struct.pack("<BBBbBBbBI", 0x80, 0x04, port, power, 0x01, 0, 0, 0x20, 0)


def send_telegram(pty_path: str, telegram: bytes) -> None:
    """Write one framed telegram to a mock brick's pty, as nxt-python's devfile backend does."""
    fd = os.open(pty_path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, struct.pack("<H", len(telegram)) + telegram)
        time.sleep(0.05)  # keep our end open until the brick has read it
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------ in process


@pytest.fixture
def target():
    """What the world process hands `apply_world_event`: its world, its bricks, its markers."""
    world = make_world(mock_fleet(2))
    world.set_obstacles(np.array([[1.0, 1.0, 0.1]]), np.array([[0.0, 0.0, 4.0, 0.05]]))
    with MockBrickFarm(world, BtTiming.instant()) as farm:
        yield SimpleNamespace(world=world, farm=farm, hidden=np.zeros(2, bool))


def test_lose_switches_the_brick_off_and_hides_the_marker_restore_undoes_both(target):
    w, server = target.world, target.farm.server("r2")
    send_telegram(server.path, set_out(PORT_B, 60))
    assert wait_for(lambda: w.power[1].any())
    reply = apply_world_event(target, {"cmd": "event", "kind": "lose", "robot": "r2"})
    assert reply["kind"] == "lose" and reply["robot"] == "r2" and reply["index"] == 1
    assert reply["off"] and reply["hidden"] and not reply["was_off"]
    assert reply["t_world"] == pytest.approx(w.t, abs=1.0)
    assert not w.enabled[1] and server.off and not w.power[1].any()
    assert not os.path.lexists(server.path)  # the link is gone, as a switched-off brick's
    assert target.hidden.tolist() == [False, True]
    assert w.enabled[0] and not target.farm.server("r1").off  # the other robot is untouched

    reply = apply_world_event(target, {"cmd": "event", "kind": "restore", "robot": "r2"})
    assert reply["was_off"] and not reply["off"] and not reply["hidden"]
    assert w.enabled[1] and not server.off and os.path.exists(server.path)
    assert target.hidden.tolist() == [False, False]
    # a new link at the same path: the brick answers commands again
    send_telegram(server.path, set_out(PORT_B, 40))
    assert wait_for(lambda: w.power[1].any())


def test_restoring_a_brick_that_is_on_keeps_its_link(target):
    server = target.farm.server("r1")
    tty = os.path.realpath(server.path)
    reply = apply_world_event(target, {"cmd": "event", "kind": "restore", "robot": "r1"})
    assert not reply["was_off"] and not reply["off"]
    assert os.path.realpath(server.path) == tty


def test_add_obstacle_extends_the_obstacles_and_keeps_the_walls(target):
    w = target.world
    reply = apply_world_event(target, {"cmd": "event", "kind": "add_obstacle", "x": 2.0,
                                       "y": 1.5, "radius_m": 0.12})
    assert reply["obstacle"] == [2.0, 1.5, 0.12] and reply["obstacles"] == 2
    np.testing.assert_allclose(w.obstacles, [[1.0, 1.0, 0.1], [2.0, 1.5, 0.12]])
    np.testing.assert_allclose(w.walls, [[0.0, 0.0, 4.0, 0.05]])
    assert w.obstacle_clearance(np.array([[2.0, 1.5]]))[0] == pytest.approx(-0.12)


@pytest.mark.parametrize(("req", "words"), [
    ({"kind": "lose", "robot": "r9"}, ["robot", "r1, r2", "'r9'"]),
    ({"kind": "restore"}, ["robot", "None"]),
    ({"kind": "explode", "robot": "r1"}, ["kind", "lose, restore, add_obstacle", "'explode'"]),
    ({}, ["kind", "None"]),
    ({"kind": "add_obstacle", "x": 1.0, "y": "2", "radius_m": 0.1}, ["y", "finite number"]),
    ({"kind": "add_obstacle", "x": 1.0, "y": 2.0}, ["radius_m", "None"]),
    ({"kind": "add_obstacle", "x": 1.0, "y": 2.0, "radius_m": -0.1}, ["radius_m", "> 0"]),
    ({"kind": "add_obstacle", "x": True, "y": 2.0, "radius_m": 0.1}, ["x", "True"]),
    ({"kind": "add_obstacle", "x": float("nan"), "y": 2.0, "radius_m": 0.1}, ["x", "nan"]),
])
def test_bad_requests_name_the_field_and_change_nothing(target, req, words):
    with pytest.raises(ValueError) as exc:
        apply_world_event(target, {"cmd": "event", **req})
    for word in words:
        assert word in str(exc.value), (word, str(exc.value))
    assert target.world.enabled.all() and not target.hidden.any()
    assert len(target.world.obstacles) == 1


# ------------------------------------------------------------------------------ end to end


def seen_in_new_frames(reader: FrameBusReader, tracker: Tracker, after: float,
                       frames: int) -> np.ndarray:
    """`seen` of the tracker for the next `frames` frames captured after `after`, (frames, N)."""
    rows: list[np.ndarray] = []
    t_end = time.monotonic() + 10.0
    while len(rows) < frames and time.monotonic() < t_end:
        f = reader.read(1.0)
        if f is None or f.t_capture <= after:
            continue
        rows.append(tracker.update(f.image, f.t_capture).seen.copy())
    assert len(rows) == frames, "the world stopped drawing frames"
    return np.array(rows)


@pytest.mark.slow
def test_world_process_acts_out_events_seen_only_through_pixels_and_the_link(tmp_path):
    camera = ROOT / "calibration/camera.yaml"
    proc, info = start_test_world(tmp_path / "world", robots=2, seed=1, linger_s=2.0)
    reader = None
    try:
        fleet = read_scenario(tmp_path / "world" / "scenario.json").fleet
        r2 = fleet.robots[1]
        pty = info.bricks[r2.brick.address]
        reader = FrameBusReader(info.shm)
        tracker = Tracker(fleet, CameraCalibration.load(camera))
        assert seen_in_new_frames(reader, tracker, 0.0, 5)[-1].all()

        def power() -> np.ndarray:
            return np.asarray(world_request(info, {"cmd": "status"})["power"])

        send_telegram(pty, set_out(PORT_B, 50))
        assert wait_for(lambda: power()[1].any())

        reply = world_request(info, {"cmd": "event", "kind": "lose", "robot": r2.name})
        t_lost = time.monotonic()
        assert reply["off"] and reply["hidden"] and reply["index"] == 1
        assert not power()[1].any() and not os.path.lexists(pty)
        seen = seen_in_new_frames(reader, tracker, t_lost, 12)
        assert seen[:, 0].all() and not seen[:, 1].any(), seen

        reply = world_request(info, {"cmd": "event", "kind": "restore", "robot": r2.name})
        t_back = time.monotonic()
        assert reply["was_off"] and not reply["off"] and not reply["hidden"]
        assert os.path.exists(pty) and not power()[1].any()  # powered up idle
        seen = seen_in_new_frames(reader, tracker, t_back, 12)
        assert seen[:, 0].all() and seen[-6:, 1].all(), seen  # found again within a few frames
        send_telegram(pty, set_out(PORT_B, 50))  # and its new link takes commands
        assert wait_for(lambda: power()[1].any())

        reply = world_request(info, {"cmd": "event", "kind": "add_obstacle", "x": 2.0, "y": 1.5,
                                     "radius_m": 0.1})
        assert reply["obstacle"] == [2.0, 1.5, 0.1] and reply["obstacles"] >= 1
        with pytest.raises(RuntimeError, match=r"ValueError: event lose: robot: .*'r9'"):
            world_request(info, {"cmd": "event", "kind": "lose", "robot": "r9"})
        with pytest.raises(RuntimeError, match="kind: expected one of"):
            world_request(info, {"cmd": "event", "kind": "teleport"})
        assert world_request(info, {"cmd": "status"})["frames"] > 0  # still alive after errors
    finally:
        if reader is not None:
            reader.close()
        stop_world(proc)


# ------------------------------------------------------------------------------ the forwarder


LOSE = MissionEvent(4.0, "lose", "r2")
RESTORE = MissionEvent(9.0, "restore", "r2")
OBSTACLE = MissionEvent(6.0, "add_obstacle", obstacle=CircleObstacle(2.0, 1.5, 0.1))


def test_event_request_encodes_world_events_and_refuses_a_switch():
    assert event_request(LOSE) == {"cmd": "event", "kind": "lose", "robot": "r2"}
    assert event_request(RESTORE) == {"cmd": "event", "kind": "restore", "robot": "r2"}
    assert event_request(OBSTACLE) == {"cmd": "event", "kind": "add_obstacle", "x": 2.0,
                                       "y": 1.5, "radius_m": 0.1}
    with pytest.raises(ValueError, match="switch"):
        event_request(MissionEvent(1.0, "switch", "column"))
    with pytest.raises(ValueError, match="no robot"):
        event_request(MissionEvent(1.0, "lose"))


def test_events_encoded_for_the_world_are_what_it_accepts(target):
    for ev in (LOSE, RESTORE, OBSTACLE):
        apply_world_event(target, event_request(ev))
    assert not target.hidden.any() and len(target.world.obstacles) == 2


def test_forwarder_sends_in_order_off_the_callers_thread():
    calls: list[tuple[dict, str]] = []
    release = threading.Event()

    def send(req: dict) -> dict:
        release.wait(2.0)  # a slow world: the loop must not wait for it
        calls.append((req, threading.current_thread().name))
        return {"ok": req["kind"]}

    with WorldEventForwarder(send) as fwd:
        t0 = time.perf_counter()
        fwd.post(LOSE, 4.01)
        fwd.post(OBSTACLE)
        fwd.post(RESTORE, 9.02)
        assert time.perf_counter() - t0 < 0.01 and not calls
        release.set()
    assert [c[0]["kind"] for c in calls] == ["lose", "add_obstacle", "restore"]
    assert {c[1] for c in calls} == {"world-events"}
    assert fwd.sent == 3 and fwd.failed == 0 and fwd.errors == []
    assert fwd.log[0] == (4.01, "lose", "r2", {"ok": "lose"})
    assert fwd.log[1][0] == 6.0 and fwd.log[1][2] == "(2, 1.5) r 0.1 m"
    s = fwd.stats()
    assert s["posted"] == 3 and s["sent"] == 3 and s["pending"] == 0
    assert s["log"][2] == {"t_s": 9.02, "kind": "restore", "target": "r2",
                           "reply": {"ok": "restore"}}
    assert not fwd._thread.is_alive()


def test_forwarder_counts_failures_prints_each_once_and_never_raises(capsys):
    def send(req: dict) -> dict:
        if req["kind"] == "lose":
            raise RuntimeError("world: ValueError: event lose: robot: expected one of r1")
        raise TimeoutError("timed out")

    fwd = WorldEventForwarder(send)
    fwd.post(LOSE)
    fwd.post(OBSTACLE)
    fwd.post(MissionEvent(1.0, "switch", "column"))  # not a world event: fails, not raised
    fwd.close(2.0)
    assert fwd.sent == 0 and fwd.failed == 3 and len(fwd.errors) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3
    assert err[0].startswith("nxtform fly: world event lose r2 failed: RuntimeError: world: "
                             "ValueError: event lose: robot")
    assert err[1].startswith("nxtform fly: world event add_obstacle (2, 1.5) r 0.1 m failed: "
                             "TimeoutError: timed out")
    assert "ValueError" in err[2] and "switch" in err[2]
    assert [e[3] for e in fwd.log] == [e.split(": ", 1)[1] for e in fwd.errors]
    assert "error" in fwd.stats()["log"][0]


def test_close_is_bounded_when_the_world_hangs(capsys):
    hang = threading.Event()

    def send(req: dict) -> dict:
        hang.wait(5.0)  # longer than close waits
        return {}

    fwd = WorldEventForwarder(send)
    for _ in range(3):
        fwd.post(LOSE)
    t0 = time.monotonic()
    fwd.close(0.3)
    assert time.monotonic() - t0 < 0.6
    # one was being sent when close gave up; the two behind it are failed, not lost silently
    assert fwd.failed == 2 and fwd.pending == 0
    assert all("close timed out after 0.3 s" in e for e in fwd.errors)
    fwd.post(RESTORE)  # after close: counted, not queued, not raised
    assert fwd.failed == 3 and "closed" in fwd.errors[-1]
    assert len(capsys.readouterr().err.splitlines()) == 3
    hang.set()
