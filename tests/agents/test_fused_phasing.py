"""The fused loop phased to its cameras: `FusedPoseSource.phase_to_cameras` starts the loop just
before the last camera of a round of messages is due, and a read then waits (bounded) for a
capture that is due, so a tick takes a fresh capture rather than reusing one.

Frames are filed straight into the source (no Zenoh: what is tested is the timing logic, on a
clock the test sets), as its subscriber files them."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from nxtform.agents.hosts import Link
from nxtform.agents.poses import PoseFrame, Sighting
from nxtform.runtime.fused_source import PHASE_FRAMES, PHASE_LEAD_NS, FusedPoseSource

PERIOD = 33_333_333  # ns, the cameras' grid
T0 = 10_000_000_000


class Clock:
    """The capture times' clock, set by the test."""

    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


def source(cameras: list[str], clock: Clock) -> FusedPoseSource:
    net = Link("floor", "ctl", bytes(32), Path("k"), (), (), 250)
    src = FusedPoseSource(net, cameras, ["r1"], session=None, clock_ns=clock)
    src.alive.update(dict.fromkeys(cameras, True))
    return src


def file(src: FusedPoseSource, clock: Clock, cam: str, k: int, lag_ns: int) -> None:
    """Camera `cam`'s frame k of the grid, filed `lag_ns` after its capture."""
    t_cap = T0 + k * PERIOD
    clock.t = t_cap + lag_ns
    with src._cond:
        src.file(PoseFrame(cam, t_cap, k, t_cap, {"r1": Sighting(1.0, 1.0, 0.0, 0.001)}))


@pytest.mark.parametrize("lags", [{"a": 9_000_000}, {"a": 7_000_000, "b": 12_000_000}])
def test_the_loop_starts_just_before_the_last_camera_of_a_round_is_due(lags):
    """One camera filed 9 ms after capture: the loop starts 1 ms before that, on the grid; two
    on one grid, filed 7 and 12 ms after: before the later one (the round's last)."""
    clock = Clock()
    src = source(list(lags), clock)
    for k in range(PHASE_FRAMES):
        for cam, lag in lags.items():
            file(src, clock, cam, k, lag)
    start = src.phase_to_cameras(50_000_000, 0.01, timeout_s=0.0)
    assert src.camera_period_ns == PERIOD and src.lag_ns == lags
    assert start >= clock.t + 50_000_000
    assert (start - T0) % PERIOD == max(lags.values()) - PHASE_LEAD_NS
    assert start - (clock.t + 50_000_000) < PERIOD  # the first such time, not a later one


def phased(clock: Clock, wait_s: float) -> FusedPoseSource:
    src = source(["a", "b"], clock)
    for k in range(PHASE_FRAMES):
        file(src, clock, "a", k, 5_000_000)
        file(src, clock, "b", k, 6_000_000)
    src.phase_to_cameras(0, wait_s, timeout_s=0.0)
    src.read(clock.t / 1e9)  # the round filed so far: used
    return src


def test_a_read_waits_for_the_due_capture_of_every_camera():
    """At the tick the next round is due within the wait: the read takes the capture filed
    while it waits (from both cameras), not the one it already had."""
    clock = Clock()
    src = phased(clock, wait_s=5.0)  # long: the filer thread is not raced
    k = PHASE_FRAMES
    clock.t = T0 + k * PERIOD + 4_000_000  # a little before a's and b's next messages

    def cameras() -> None:
        threading.Event().wait(0.05)
        file(src, clock, "a", k, 5_000_000)
        threading.Event().wait(0.05)
        file(src, clock, "b", k, 6_000_000)

    filer = threading.Thread(target=cameras)
    filer.start()
    r = src.read((T0 + k * PERIOD) / 1e9)
    filer.join(5.0)
    assert r.t_capture == pytest.approx((T0 + k * PERIOD) / 1e9)
    assert src.stale_reads == 0 and src.partial_reads == 0 and src.reads == 2
    assert src.phasing()["waited_ms"]["n"] == 1


def test_a_capture_that_does_not_come_is_waited_for_only_as_long_as_the_wait():
    """No new capture: the read returns after its wait with the old one, counted as reused;
    a camera overdue by more than a period is not waited for at all."""
    clock = Clock()
    src = phased(clock, wait_s=0.05)
    k = PHASE_FRAMES
    clock.t = T0 + k * PERIOD + 4_000_000
    r = src.read(clock.t / 1e9)
    assert r.t_capture == pytest.approx((T0 + (k - 1) * PERIOD) / 1e9)
    assert src.stale_reads == 1 and src.partial_reads == 1
    assert src.phasing()["captures_reused"] == 1 and src.phasing()["waited_ms"]["n"] == 1
    clock.t += 3 * PERIOD  # long overdue: stalled, not waited for
    src.read(clock.t / 1e9)
    assert src.stale_reads == 2 and src.phasing()["waited_ms"]["n"] == 1


def test_unphased_reads_never_wait():
    """Before `phase_to_cameras` (or with a wait of 0) a read takes what is filed."""
    clock = Clock()
    src = source(["a"], clock)
    file(src, clock, "a", 0, 5_000_000)
    src.read(clock.t / 1e9)
    src.read(clock.t / 1e9)
    assert src.stale_reads == 1 and src.phasing()["waited_ms"]["n"] == 0
