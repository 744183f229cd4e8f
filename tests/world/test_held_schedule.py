"""Held time is exact: the lockstep stepper's schedule at any start time and frame rate.

The stepper (`hw_mock.lockstep.Stepper`) is driven here the way nxtform drives it on held time
(`nxtform.simlink.lockstep`): a fixed-rate loop whose waits are advances, and a frame reader
that, finding no new frame, advances to the `next_publication_ns` the world sent. The world is
a small one of the test's: the real world clock and grids, bricks whose telegrams go through
the real Bluetooth channel model, and recorders where the physics and the camera would be.
Across start times from 0 to 10^7 s (months of uptime) and frame rates of 10-120 Hz, no frame,
truth sample or brick delivery is lost, repeated or late by a nanosecond, and every wait for a
frame finds one: the failure of issue "held time is exact" was a frame published one ulp after
the time the controller advanced to.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from hw_mock.bt_timing import BtTiming, Channel, Delivery
from hw_mock.clock import WorldClock
from hw_mock.lockstep import RENDER_MODEL_NS, Stepper
from hw_mock.schedule import Grid
from nxtform.timebase import NS_PER_S, parse_s_ns, period_ns, s_to_ns


@dataclass
class ChannelBrick:
    """A brick that admits telegrams to the real channel model and records its deliveries."""

    name: str
    clock: WorldClock
    channel: Channel
    frames_in_session: int = 0
    pending: list[bytes] = field(default_factory=list)
    deliveries: list[Delivery] = field(default_factory=list)
    delivered: list[tuple[int, int]] = field(default_factory=list)  # (due, delivered at)
    scheduled: int = 0

    @property
    def connected(self) -> bool:
        return True

    @property
    def stalled(self) -> bool:
        return False

    def read_held(self) -> None: ...

    def hold(self) -> None: ...

    def release(self) -> None: ...

    def write(self, n: int) -> None:
        """The host writes n telegrams during a tick (the second asks for a reply)."""
        self.pending += [bytes([0x80 if i != 1 else 0x00, 0x04, i]) for i in range(n)]

    def admit_held(self, t_arrival_ns: int) -> int:
        for tgram in self.pending:
            d, _ = self.channel.admit(t_arrival_ns, tgram, tgram[0] == 0x00)
            if not self.deliveries or self.deliveries[-1] is not d:
                self.deliveries.append(d)
                self.scheduled += 1
        n, self.pending = len(self.pending), []
        return n

    def next_due_ns(self) -> int | None:
        return self.deliveries[0].t_effect_ns if self.deliveries else None

    def run_due(self, now: int) -> None:
        assert now == self.clock.now_ns()
        while self.deliveries and self.deliveries[0].t_effect_ns <= now:
            d = self.deliveries.pop(0)
            if d is self.channel.open:
                self.channel.close_burst()
            self.delivered.append((d.t_effect_ns, now))


class RecordingWorld:
    """A `SteppedWorld` that records what the stepper makes it do, and when."""

    def __init__(self, start_ns: int, fps: float, exposure_ns: int, n_bricks: int) -> None:
        self.clock = WorldClock(start_ns)
        t0 = self.clock.hold()  # the grids start where held time does: none of it is past
        self.frame_grid = Grid(t0, period_ns(fps))
        self.publish_lag_ns = exposure_ns // 2 + RENDER_MODEL_NS
        self.next_frame = 1
        self.truth_grid = Grid(t0, period_ns(100.0))
        self.next_truth = 0
        self._bricks = [ChannelBrick(f"r{i + 1}", self.clock, Channel(BtTiming()))
                        for i in range(n_bricks)]
        self.published: list[tuple[int, int]] = []  # (frame index, clock at publication)
        self.truth: list[tuple[int, int]] = []  # (sample index, clock at the sample)
        self.physics_t = t0

    @property
    def bricks(self) -> list[ChannelBrick]:
        return self._bricks

    @property
    def frames_published(self) -> int:
        return len(self.published)

    def advance_to_ns(self, t_ns: int) -> None:
        assert t_ns >= self.physics_t, "the physics never goes back"
        self.physics_t = t_ns

    def publish_frame(self, k: int) -> None:
        self.published.append((k, self.clock.now_ns()))

    def sample_truth(self) -> None:
        now = self.clock.now_ns()
        self.truth.append((self.next_truth, now))
        self.next_truth = self.truth_grid.first_after(now)

    def act(self, event: dict[str, Any]) -> dict[str, Any]:
        return {}


def fly_held(world: RecordingWorld, rate_hz: float | None, ticks: int, host_delay_ns: int,
             telegrams: list[int]) -> tuple[int, int]:
    """Run `ticks` ticks as nxtform's held-time loop does, at `rate_hz` or (None) on the
    camera's own grid; returns (reads that found a frame, reads that waited for one)."""
    stepper = Stepper(world, host_delay_ns)
    grid = stepper.begin()
    next_pub = grid["next_publication_ns"]
    now = grid["t_ns"]
    seen = 0  # frames taken by the reader
    found = waited = 0
    # phased to the camera: the loop starts at the next publication; with the loop at the
    # camera's rate its grid is the camera's
    t0 = next_pub
    loop_period = grid["frame_period_ns"] if rate_hz is None else period_ns(rate_hz)
    for k in range(ticks):
        reply = stepper.advance(t0 + k * loop_period, {}, [])
        now, next_pub = reply["t_ns"], reply["next_publication_ns"]
        if reply["frames"] == seen:  # no new frame: wait for the one the world names
            waited += 1
            reply = stepper.advance(next_pub, {}, [])
            now, next_pub = reply["t_ns"], reply["next_publication_ns"]
            assert reply["frames"] > seen, "advanced to a publication and found no frame"
        found += 1
        seen = reply["frames"]
        for i, brick in enumerate(world.bricks):
            brick.write(telegrams[(k + i) % len(telegrams)])
    # let every delivery land: the last tick's telegrams are admitted by the next advance, and
    # a fast loop writing 4 telegrams a tick keeps a backlog
    stepper.advance(now, {}, [])
    last_due = max((d.t_effect_ns for b in world.bricks for d in b.deliveries), default=now)
    stepper.advance(last_due, {}, [])
    return found, waited


def check(world: RecordingWorld) -> None:
    fg, lag = world.frame_grid, world.publish_lag_ns
    ks = [k for k, _ in world.published]
    assert ks == list(range(1, len(ks) + 1)), "a frame lost or repeated"
    assert all(t == fg.at(k) + lag for k, t in world.published), "a frame published late"
    js = [j for j, _ in world.truth]
    assert js == list(range(len(js))), "a truth sample lost or repeated"
    assert all(t == world.truth_grid.at(j) for j, t in world.truth), "a truth sample late"
    for brick in world.bricks:
        assert len(brick.delivered) == brick.scheduled and not brick.deliveries
        assert all(due == at for due, at in brick.delivered), "a delivery late"
        assert [d for d, _ in brick.delivered] == sorted(d for d, _ in brick.delivered)


START_NS = st.integers(min_value=0, max_value=10**7 * NS_PER_S)
FPS = st.floats(min_value=10.0, max_value=120.0, allow_nan=False)


@given(start_ns=START_NS, fps=FPS,
       exposure_ns=st.integers(min_value=100_000, max_value=20_000_000),
       host_delay_ns=st.integers(min_value=0, max_value=10_000_000),
       telegrams=st.lists(st.integers(min_value=0, max_value=4), min_size=1, max_size=5))
@example(start_ns=0, fps=30.0, exposure_ns=2_000_000, host_delay_ns=6_000_000, telegrams=[4])
@example(start_ns=parse_s_ns("2444.2"), fps=30.0, exposure_ns=2_000_000,
         host_delay_ns=6_000_000, telegrams=[2, 3])
@example(start_ns=10**5 * NS_PER_S, fps=30.0, exposure_ns=2_000_000, host_delay_ns=6_000_000,
         telegrams=[2])
@example(start_ns=10**7 * NS_PER_S, fps=120.0, exposure_ns=2_000_000,
         host_delay_ns=6_000_000, telegrams=[4, 0])
def test_a_loop_at_the_camera_rate_takes_every_frame_on_its_publication(
        start_ns, fps, exposure_ns, host_delay_ns, telegrams):
    world = RecordingWorld(start_ns, fps, exposure_ns, n_bricks=2)
    found, waited = fly_held(world, None, 90, host_delay_ns, telegrams)
    check(world)
    # one advance a tick: each tick's deadline is a publication, and it brings the frame
    assert found == 90 and waited == 0
    assert len(world.published) >= 90


@given(start_ns=START_NS, fps=FPS,
       rate_hz=st.floats(min_value=5.0, max_value=150.0, allow_nan=False),
       telegrams=st.lists(st.integers(min_value=0, max_value=4), min_size=1, max_size=5))
@example(start_ns=parse_s_ns("2444.2"), fps=30.0, rate_hz=50.0, telegrams=[4])
def test_a_loop_at_another_rate_loses_no_frame_and_every_wait_finds_one(
        start_ns, fps, rate_hz, telegrams):
    world = RecordingWorld(start_ns, fps, 2_000_000, n_bricks=1)
    found, _ = fly_held(world, rate_hz, 60, s_to_ns(0.006), telegrams)
    check(world)
    assert found == 60


@pytest.mark.parametrize("start_ns", [0, 2_444_200_000_000, 10**16 + 7])
def test_a_world_clock_started_held_stands_exactly_at_its_start(start_ns):
    clock = WorldClock(start_ns, held=True)
    assert clock.held and clock.now_ns() == start_ns and clock.hold() == start_ns
    clock.set_ns(start_ns + 5)
    assert clock.now_ns() == start_ns + 5
    assert clock.release() >= start_ns + 5 and not clock.held
