"""Lockstep: a controller holds the world's clock and moves it tick by tick (`--fast`).

Protocol, on one connection to the world's control socket, one JSON object a line each way;
every time is an integer of nanoseconds on the world's clock (`nxtform.timebase`):

    -> {"cmd": "lockstep", "handover_s": .., "host_delay_ns": ..}
    <- {"t_ns": <world time>, "frame_t0_ns": .., "frame_period_ns": .., "publish_lag_ns": ..,
        "next_publication_ns": .., "host_delay_ns": .., "fps": ..}
    -> {"cmd": "advance", "to_ns": <t>, "expect": {"<robot>": <telegrams>}, "events": [..]}
    <- {"t_ns": <t>, "frames": <frames published>, "next_publication_ns": ..,
        "barrier_timeouts": <n>}
    -> {"cmd": "release"}            (or the connection closes, or no request for handover_s)
    <- {"t_ns": <world time>}

Frame k of the camera is exposed around `frame_t0_ns + k * frame_period_ns` and published at
that time plus `publish_lag_ns` (half the exposure, then the modelled drawing time). The world
publishes a frame when held time reaches its publication, compared as integers, and every reply
names the publication of the next frame it will draw (`next_publication_ns`): a controller that
waits for a frame advances to exactly that time and finds it, whatever the start time.

An advance first reads, on the stepper's own thread, what the controller wrote to each brick,
and waits (bounded) until each has as many telegrams on its current link as the controller says
it wrote (`expect`): what the controller sent during its tick reaches the world before time
moves, however the two processes were scheduled. Those telegrams are then
admitted to the Bluetooth channel model at the world's time plus `host_delay_ns` (the tick's own
computing time, which is zero on a held clock), the mission `events` are acted out, and the
world is stepped to `to_ns` event by event: deliveries and replies when the channel model says,
camera frames at their publication, true poses on their grid. When the controller is gone
(closed connection, or silent for `handover_s` of wall time: a killed controller) the world runs
free again, so the bricks' lease stops the robots as it would on a real floor.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Protocol

from hw_mock.clock import WorldClock
from hw_mock.schedule import Grid

# How long an advance waits for the telegrams the controller says it wrote (wall time). They
# are in the ptys already; only a loaded machine keeps the bricks' threads from reading them,
# and time must not move before they have (a telegram admitted an advance late changes the run),
# so the wait is long (under the controller's 10 s for a reply); one that ends without them is
# counted (`barrier_timeouts`).
BARRIER_S = 5.0
# Drawing a frame, as the free-running camera takes about this long after its exposure ends.
RENDER_MODEL_NS = 3_000_000
# Bounded work per advance: a step never stands still, but never loop forever either.
MAX_EVENTS = 100_000


class HeldBrick(Protocol):
    """What the stepper needs of a mock brick server in lockstep."""

    name: str
    frames_in_session: int

    @property
    def connected(self) -> bool: ...

    @property
    def stalled(self) -> bool: ...

    def read_held(self) -> None: ...

    def hold(self) -> None: ...

    def release(self) -> None: ...

    def admit_held(self, t_arrival_ns: int) -> int: ...

    def next_due_ns(self) -> int | None: ...

    def run_due(self, now: int) -> None: ...


class SteppedWorld(Protocol):
    """What the stepper moves: the world process, or a small world of a test."""

    clock: WorldClock
    frame_grid: Grid
    publish_lag_ns: int
    next_frame: int  # the next frame index to draw
    truth_grid: Grid
    next_truth: int  # the next truth sample's index on truth_grid

    @property
    def bricks(self) -> Sequence[HeldBrick]: ...

    @property
    def frames_published(self) -> int: ...

    def advance_to_ns(self, t_ns: int) -> None: ...

    def publish_frame(self, k: int) -> None: ...

    def sample_truth(self) -> None: ...

    def act(self, event: dict[str, Any]) -> dict[str, Any]: ...


class Stepper:
    """Moves a held world: barrier, admission, then events in time order up to `to_ns`."""

    def __init__(self, wp: SteppedWorld, host_delay_ns: int) -> None:
        self.wp = wp
        self.host_delay_ns = int(host_delay_ns)
        self.barrier_timeouts = 0
        self.advances = 0

    def next_publication_ns(self) -> int:
        """When the next frame the world will draw is published."""
        return self.wp.frame_grid.at(self.wp.next_frame) + self.wp.publish_lag_ns

    def begin(self) -> dict[str, Any]:
        """Hold the clock and the bricks, and publish what fell due just before (the free
        world's threads had not got to it); returns the world time and the camera's grid."""
        wp = self.wp
        t = wp.clock.hold()
        for server in wp.bricks:
            server.hold()
        grid = wp.frame_grid
        # a camera thread behind by more than a frame skips to the newest, as it does itself
        wp.next_frame = max(wp.next_frame, grid.first_after(t - wp.publish_lag_ns) - 1)
        self._step_to(t)
        return {"t_ns": t, "frame_t0_ns": grid.t0_ns, "frame_period_ns": grid.period_ns,
                "publish_lag_ns": wp.publish_lag_ns,
                "next_publication_ns": self.next_publication_ns(),
                "host_delay_ns": self.host_delay_ns}

    def end(self) -> int:
        """Hand the clock back: the bricks serve on their own and time runs on from here."""
        for server in self.wp.bricks:
            server.release()
        return self.wp.clock.release()

    def advance(self, to_ns: int, expect: dict[str, int], events: list[dict[str, Any]]
                ) -> dict[str, Any]:
        """Barrier, then the events and the tick's telegrams at the held time, then step."""
        wp = self.wp
        self._barrier(expect)
        with wp.clock.mutex:
            now = wp.clock.now_ns()
            for ev in events:
                wp.act(ev)
            for server in wp.bricks:
                server.admit_held(now + self.host_delay_ns)
            self._step_to(int(to_ns))
        self.advances += 1
        return {"t_ns": wp.clock.now_ns(), "frames": wp.frames_published,
                "next_publication_ns": self.next_publication_ns(),
                "barrier_timeouts": self.barrier_timeouts}

    def _step_to(self, to_ns: int) -> None:
        """Step the world event by event to to_ns (or stand where it is, for a time past):
        everything due at or before the time reached happens, in time order, exactly at its
        time; after it the next frame's publication is later than the world's time."""
        wp = self.wp
        with wp.clock.mutex:
            now = wp.clock.now_ns()
            for _ in range(MAX_EVENTS):
                t_frame = self.next_publication_ns()
                t_truth = wp.truth_grid.at(wp.next_truth)
                due = [d for d in (s.next_due_ns() for s in wp.bricks) if d is not None]
                t_next = max(now, min(to_ns, t_frame, t_truth, *due))
                wp.advance_to_ns(t_next)
                wp.clock.set_ns(t_next)
                now = t_next
                for server in wp.bricks:
                    server.run_due(now)
                if now >= t_frame:
                    wp.publish_frame(wp.next_frame)
                    wp.next_frame += 1
                if now >= t_truth:
                    wp.sample_truth()
                if now >= to_ns and now < self.next_publication_ns() and (
                        now < wp.truth_grid.at(wp.next_truth)):
                    break

    def _barrier(self, expect: dict[str, int]) -> None:
        """Read what the controller wrote to the bricks until each it names has its telegrams
        (bounded; a brick with no link, or a stalled one, loses what was written). Every brick
        is read: a link connecting is not named, and its requests are taken all the same."""
        bricks = self.wp.bricks
        by_name = {s.name: s for s in bricks}
        servers = [(by_name[name], int(n)) for name, n in expect.items()]
        t_end = time.monotonic() + BARRIER_S
        while True:
            for brick in bricks:
                brick.read_held()
            if not any(s.frames_in_session < n and s.connected and not s.stalled
                       for s, n in servers):
                return
            if time.monotonic() > t_end:
                self.barrier_timeouts += 1
                return
            time.sleep(0.0001)
