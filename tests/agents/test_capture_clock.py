"""Cameras on several hosts: a camera agent on a device stamps each capture on its host's wall
clock (`--capture-clock wall`, the default for a device), which chrony or PTP keeps in step
across hosts, and the controller moves it onto its own loop clock by the offset between its
host's wall clock and the loop's, read as the message is filed. Each host's monotonic clock
starts at its own boot: compared across hosts, those capture times are hours apart."""

from __future__ import annotations

import math
import time

import pytest

from nxtform.agents import wire
from nxtform.agents.hosts import Link
from nxtform.agents.poses import PoseFrame, Sighting
from nxtform.runtime.camera_agent import CameraAgent
from nxtform.runtime.fused_source import FusedPoseSource

HOUR_NS = 3_600_000_000_000


def _source(tmp_path, clock_ns) -> FusedPoseSource:
    net = Link("floor", "ctl", bytes(32), tmp_path / "k", ("tcp/127.0.0.1:1",), (), 250)
    return FusedPoseSource(net, ["a", "b"], ["r1"], session=None, clock_ns=clock_ns)


def test_wall_clock_captures_of_two_hosts_land_on_the_loops_clock(tmp_path):
    # the controller's loop clock: this host's monotonic clock (hardware), here an hour ahead
    # of it, as a host up an hour longer would be
    src = _source(tmp_path, lambda: time.monotonic_ns() + HOUR_NS)
    s = Sighting(1.0, 1.0, 0.0, 0.002)
    t0 = time.monotonic_ns()
    captured_wall = time.time_ns() - 20_000_000  # both cameras captured 20 ms ago
    for cam in ("a", "b"):
        pf = src.on_loop_clock(PoseFrame(cam, 1, 7, captured_wall, {"r1": s}, clock="wall"))
        with src._cond:  # as the subscriber's callback files a checked frame
            src.file(pf)
    since_ms = (time.monotonic_ns() - t0) / 1e6  # however long this machine took meanwhile
    ages = src.ages()
    for cam in ("a", "b"):  # 20 ms old on the loop's clock (not an hour)
        assert 19.9 <= ages[cam]["p50"] <= 20.1 + since_ms, (ages, since_ms)
    # the two cameras' captures of the same instant agree on the loop's clock (each moved by
    # the offset read as it was filed: microseconds apart), well within the blend's window
    times = src.capture_times()
    assert len(times) == 2 and max(times) - min(times) < 1_000_000 < src.sync_ns
    now_s = (time.monotonic_ns() + HOUR_NS) / 1e9
    r = src.read(now_s)
    since_s = (time.monotonic_ns() - t0) / 1e9
    assert r.valid[0] and 0.0199 <= now_s - r.t_capture <= 0.0201 + since_s
    # a host capture time is taken as it is (one host: the loop's own clock)
    pf = PoseFrame("a", 2, 8, 123, {}, clock="host")
    assert src.on_loop_clock(pf) is pf


def test_a_camera_agent_stamps_captures_on_the_clock_it_is_given():
    agent = CameraAgent.__new__(CameraAgent)  # its stamping alone: no camera, no session
    t_capture = time.monotonic() - 0.010  # a device frame captured 10 ms ago
    agent.capture_clock = "host"
    assert math.isclose(agent.capture_ns(t_capture), t_capture * 1e9, abs_tol=1)
    agent.capture_clock = "wall"
    assert agent.capture_ns(t_capture) == pytest.approx(time.time_ns() - 10_000_000,
                                                        abs=2_000_000)


def test_the_capture_clock_travels_in_the_message_and_nothing_else_is_taken():
    pf = PoseFrame("a", 5, 9, 42, {"r1": Sighting(1.0, 2.0, 0.5, 0.003)}, clock="wall")
    body = pf.body()
    assert body["clock"] == "wall" and PoseFrame.parse(body) == pf
    legacy = {k: v for k, v in body.items() if k != "clock"}  # a sender that does not say
    assert PoseFrame.parse(legacy).clock == "host"
    assert PoseFrame.parse({**body, "clock": "gps"}) is None
    assert body["v"] == wire.PROTOCOL
