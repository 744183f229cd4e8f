"""Simulated time for the whole loop (`nxtform fly --dry-run --fast`): the world in lockstep.

The very same pipeline as in real time (pixels from the world's camera through the tracker,
commands through nxt-python to the mock bricks on ptys) runs on the world's clock, which this
side holds: time stands still while a tick computes and moves when the loop waits. A wait is an
advance: `LockstepClock.sleep_until_ns(t)` first makes sure the bricks have read what the links
wrote (`LinkSet.flush`, the world's barrier), then asks the world to step to t, acting out
the mission events posted since the last advance at that moment. `LockstepFrames` is the
camera: a read that has to wait for the next frame advances time to when it is published, an
integer the world sends with every reply, so that the world and this side never compute the same
instant two ways (`nxtform.timebase`).

Before the loop and after it the world runs free (connecting the links needs replies in wall
time); `take()` holds its clock, `release()` hands it back, and the world takes it back by
itself when this process dies (`hw_mock.lockstep`), so a killed controller's robots are stopped
by their leases as on a real floor. Protocol in `hw_mock.lockstep` (the world's side).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import numpy as np

from nxtform.clocks import Meanwhile, RealClock
from nxtform.drive.nxt_link import NxtLink, settle_links
from nxtform.scenario.mission import MissionEvent
from nxtform.simlink.client import JsonLinesClient, WorldLinkError
from nxtform.simlink.events import event_request
from nxtform.timebase import ns_to_s, s_to_ns
from nxtform.vision.camera import Frame, FrameSource
from nxtform.vision.frame_bus import FrameBusReader

T = TypeVar("T")

# Each request gets this long (wall time) for its reply; an advance draws a frame or two.
REPLY_TIMEOUT_S = 10.0
# The world takes its clock back after this long without a request (a stuck controller; a
# killed one closes the connection and is noticed at once). As long as a reply's own bound: a
# live controller on a loaded machine was silent for over 2 s between two advances, and lost
# its clock mid-run; on held time nothing moves while it is silent, so waiting costs nothing.
HANDOVER_S = 10.0
# Held time given to the last commands before the clock is handed back: the Bluetooth model
# delivers a brake within about 30 ms.
RELEASE_SETTLE_NS = 50_000_000
# Held time while the links connect moves in steps this long (their Bluetooth round trips are
# about 77 ms: a step is a fraction of one), each once every link not yet up has its request
# at its brick or waits to retry (waited for at most CONNECT_WAIT_S of wall time: a link
# thread of a loaded machine is slow to write).
CONNECT_STEP_NS = 5_000_000
CONNECT_WAIT_S = 1.5


# A round trip this quick bounds the offset's error well enough (half of it): stop there.
OFFSET_GOOD_RTT_NS = 300_000
# After the first tries, one this quick will do (the offset then wrong by at most 1 ms): a
# machine whose round trips are never under OFFSET_GOOD_RTT_NS does not wait the whole budget.
OFFSET_FAIR_RTT_NS = 2_000_000


def world_clock_offset_ns(control_path: str, tries: int = 25, budget_s: float = 2.0) -> int:
    """The world's time minus `time.monotonic_ns()`, in ns (0 for a world that never was in
    lockstep and started on this machine's clock; after lockstep its time runs on from where
    the controller left it): the midpoint of the quickest round trip, which is wrong by at
    most half of it. It stops at the first under `OFFSET_GOOD_RTT_NS`; else it takes `tries`
    of them, and more while none is under `OFFSET_FAIR_RTT_NS`, for up to `budget_s` of wall
    time in all: on a loaded machine the quickest of 5 once left a handed-back world's frames
    looking younger than their capture (a median age below 0 at the controller's ticks, load
    5), and the quickest of 25 did too (-7.5 ms, load 10-12)."""
    best: tuple[int, int] | None = None
    t_end = time.monotonic() + budget_s
    with JsonLinesClient(control_path, REPLY_TIMEOUT_S) as client:
        for k in itertools.count():
            t0 = time.monotonic_ns()
            reply = client.ask({"cmd": "clock"})
            t1 = time.monotonic_ns()
            if reply.get("controlled"):
                raise WorldLinkError("another controller holds the world's clock")
            if best is None or t1 - t0 < best[0]:
                best = (t1 - t0, int(reply["t_ns"]) - (t0 + t1) // 2)
            if best[0] <= OFFSET_GOOD_RTT_NS or (k + 1 >= tries and (
                    best[0] <= OFFSET_FAIR_RTT_NS or time.monotonic() > t_end)):
                break
    assert best is not None
    return best[1]


class HeldLinks(Protocol):
    """What held time needs of the run's links: a `LinkSet`, or links some of which brick
    agents hold (`nxtform.agents.remote.FleetLinks`)."""

    flush_timeouts: int

    def flush(self, timeout_s: float | None = None, to_ns: int | None = None
              ) -> dict[str, int]: ...

    def pace_by_commands(self, on: bool) -> None: ...

    def local(self) -> list[NxtLink]: ...

    def moved(self) -> None: ...


class LockstepClock:
    """The loop's clock, held: `now_ns()` is the world's time, `sleep_until_ns` steps the
    world. Every time exchanged with the world is an integer of ns."""

    def __init__(self, control_path: str, links: HeldLinks | None = None,
                 host_delay_s: float | None = None, offset_ns: int = 0) -> None:
        self.control_path = control_path
        self.links = links
        self.host_delay_s = host_delay_s
        self._client: JsonLinesClient | None = None
        self._t_ns = 0
        self._free = RealClock(offset_ns)  # the world's time while it runs free
        self._events: list[dict[str, Any]] = []
        self.grid: dict[str, Any] = {}
        # The tick's computing time as the world models it (seconds), known once taken.
        self.modelled_delay_s: float | None = None
        # When the next frame the world will draw is published (from its every reply).
        self.next_publication_ns = 0
        self.frames = 0
        self.advances = 0
        self.barrier_timeouts = 0
        self.advance_ms: list[float] = []  # wall time per advance (the world's share)
        self.setup_advances = 0  # before the flight (links connecting, phasing)
        # What follows the world's frames (`follow_frames`: camera agents tracking what it
        # published), called after every advance, once the links have settled.
        self.followers: list[Callable[[], None]] = []

    # ------------------------------------------------------------------------ session

    @property
    def held(self) -> bool:
        return self._client is not None

    def take(self) -> int:
        """Hold the world's clock; returns the world time it stands at (ns)."""
        self._client = JsonLinesClient(self.control_path, REPLY_TIMEOUT_S)
        req: dict[str, Any] = {"cmd": "lockstep", "handover_s": HANDOVER_S}
        if self.host_delay_s is not None:
            req["host_delay_ns"] = s_to_ns(self.host_delay_s)
        self.grid = self._ask(req)
        self._t_ns = int(self.grid["t_ns"])
        if self.links is not None:  # from now on a link writes only what a tick hands it
            self.links.pace_by_commands(True)
        self.next_publication_ns = int(self.grid["next_publication_ns"])
        self.modelled_delay_s = ns_to_s(int(self.grid["host_delay_ns"]))
        return self._t_ns

    def pending(self) -> dict[str, int]:
        """Requests each brick has read and not yet answered (by brick name)."""
        return dict(self._ask({"cmd": "pending"})["pending"])

    def connect_step(self) -> None:
        """One step of held time while the links connect (`settle_connecting`, then
        CONNECT_STEP_NS): each request is admitted at the same held time in every run, and a
        robot that cannot connect costs no wall time."""
        self.sleep_until_ns(self._t_ns + CONNECT_STEP_NS)

    def settle_connecting(self) -> None:
        """Before and after held time moves: wait (at most CONNECT_WAIT_S of wall time) until
        every link of this process that is connecting, at the start or again after a loss, has
        its next request at its brick or waits to try again later than now, and every link
        whose reply is overdue has given its session up (`nxt_link.settle_links`). What a link
        does of its own then falls at the same held times in every run, however its thread was
        scheduled. Links brick agents hold are settled by their agents (`HeldLinks.moved`)."""
        if self.links is not None:
            settle_links(self.links.local(), self._t_ns, self.pending, CONNECT_WAIT_S)

    def flight_starts(self) -> None:
        """From here `advances` and their wall times count the flight's; those before (links
        connecting on held time) are `setup_advances`."""
        self.setup_advances += self.advances
        self.advances = 0
        self.advance_ms.clear()

    def release(self) -> None:
        """Let the world's bricks take what the links wrote last, and run the world free."""
        if self._client is None:
            return
        try:
            if self.links is not None:  # the last commands (the brakes) land on held time
                t = self._t_ns + RELEASE_SETTLE_NS
                self._advance(t, self.links.flush(to_ns=t))
            reply = self._ask({"cmd": "release"})
            self._free = RealClock(int(reply["t_ns"]) - time.monotonic_ns())
        finally:
            if self.links is not None:
                self.links.pace_by_commands(False)
            self._close()

    def _close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()

    # ------------------------------------------------------------------------ the clock

    def now_ns(self) -> int:
        return self._t_ns if self._client is not None else self._free.now_ns()

    def now(self) -> float:
        return ns_to_s(self.now_ns())

    def sleep_until_ns(self, t_ns: int, meanwhile: Meanwhile | None = None) -> None:
        """Flush the links, then step the world to t_ns (no-op for a time already past);
        `meanwhile` runs while the world steps. Connecting links are settled on both sides of
        the step: before it (after the flush), so their requests go with it; after it, so that
        what it delivered to them (a reply, a link up) is what the next tick sees of them."""
        if self._client is None:
            self._free.sleep_until_ns(t_ns, meanwhile)
            return
        if t_ns > self._t_ns or self._events:
            # with followers, a frame at a time: each sees every frame the world publishes
            while self.followers and self._t_ns < self.next_publication_ns < t_ns:
                self._step(self.next_publication_ns, None)
            self._step(max(t_ns, self._t_ns), meanwhile)
        elif meanwhile is not None:
            meanwhile()

    def _step(self, to_ns: int, meanwhile: Meanwhile | None) -> None:
        """One advance to `to_ns`: the links flushed and settled, shown the time it moves to
        and settled there, the world stepped, the links settled again and the followers caught
        up.

        The links see `to_ns` before the world steps, and what falls due for them by then (a
        retry to connect, a reply now overdue) they do before the world's barrier reads the
        bricks: shown it only with the advance, a link waiting to retry started connecting
        while the barrier read, and its first request was admitted at this advance or the next
        by how the threads ran (tests/simlink/test_lockstep.py's loss and restore: the robot up
        a tick apart in one run of four on a loaded machine)."""
        expect = self.links.flush(to_ns=to_ns) if self.links is not None else {}
        self.settle_connecting()  # after the flush: a link may give up in its command's turn
        self._t_ns = max(self._t_ns, int(to_ns))
        self.settle_connecting()  # what falls due by to_ns, its requests at the bricks
        self._advance(to_ns, expect, meanwhile)
        self.settle_connecting()
        self.links_moved()
        for follow in self.followers:
            follow()

    def follow_frames(self, follow: Callable[[], None]) -> None:
        """`follow` after every advance, and held time moved a frame's publication at a time
        from now: what it waits for (camera agents' poses of the newest frame) then always
        sees every frame, however long the loop's wait (the flight's set-up, a stall)."""
        self.followers.append(follow)

    def links_moved(self) -> None:
        """Held time has moved: links elsewhere (an agent's) settle what it delivered, and say
        how they stand, before the next tick looks at them."""
        if self.links is not None:
            self.links.moved()

    def post_event(self, ev: MissionEvent) -> None:
        """A mission event for the world, acted out at the start of the next advance."""
        self._events.append(event_request(ev))

    def _advance(self, t_ns: int, expect: dict[str, int], meanwhile: Meanwhile | None = None
                 ) -> None:
        w0 = time.perf_counter()
        events, self._events = self._events, []
        req = {"cmd": "advance", "to_ns": int(t_ns), "expect": expect, "events": events}
        # The links' threads read the time it moves to from now on: what they do with what the
        # world delivers on the way (a reply, a session up) is stamped with that time, whether
        # they run before or after its reply comes back.
        self._t_ns = max(self._t_ns, int(t_ns))
        if meanwhile is None:
            self._moved(self._ask(req), w0)
            return
        self._call(lambda client: client.send(req))  # in two halves, the loop's work between
        try:
            meanwhile()
        finally:  # the reply is taken (and the clock moved) whatever meanwhile did
            self._moved(self._call(lambda client: client.reply("advance")), w0)

    def _moved(self, reply: dict[str, Any], w0: float) -> None:
        """The world's reply to an advance: where it stands now, and its next publication."""
        self.advance_ms.append((time.perf_counter() - w0) * 1e3)
        self._t_ns = int(reply["t_ns"])
        self.next_publication_ns = int(reply["next_publication_ns"])
        self.frames = int(reply["frames"])
        self.barrier_timeouts = int(reply["barrier_timeouts"])
        self.advances += 1

    def _ask(self, req: dict[str, Any]) -> dict[str, Any]:
        return self._call(lambda client: client.ask(req))

    def _call(self, use: Callable[[JsonLinesClient], T]) -> T:
        """`use` on the held connection; a connection the world closed is let go of."""
        client = self._client
        if client is None:
            raise WorldLinkError("the world's clock is not held")
        try:
            return use(client)
        except WorldLinkError:
            if not client.open:
                self._client = None
            raise

    def newest_frame(self) -> int:
        """The index of the newest frame the world has published (-1: none yet): the one
        before its next publication, which every reply names (frame k is published at
        `frame_t0_ns + k * frame_period_ns + publish_lag_ns`, as integers)."""
        if self.frames <= 0:
            return -1
        g = self.grid
        return (self.next_publication_ns - int(g["publish_lag_ns"]) - int(g["frame_t0_ns"])
                ) // int(g["frame_period_ns"]) - 1

    def stats(self) -> dict[str, Any]:
        a = np.asarray(self.advance_ms) if self.advance_ms else np.zeros(1)
        return {"advances": self.advances, "setup_advances": self.setup_advances,
                "barrier_timeouts": self.barrier_timeouts,
                "flush_timeouts": 0 if self.links is None else self.links.flush_timeouts,
                "advance_p50_ms": float(np.median(a)),
                "advance_p99_ms": float(np.percentile(a, 99)),
                "host_delay_s": self.modelled_delay_s}


class LockstepFrames:
    """The world's frame ring read on held time: waiting for a frame advances to the world's
    next publication, the integer time the world itself publishes it at (or to the end of the
    wait, when that comes first). The world draws only during an advance, so the ring's frames
    are lent rather than copied (`FrameBusReader.lend`): a tick tracks its frame in place."""

    def __init__(self, inner: FrameSource, clock: LockstepClock) -> None:
        self.inner = inner
        self.clock = clock
        if isinstance(inner, FrameBusReader):
            inner.lend = True

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        frame = self.inner.read(0.0)
        if frame is None and timeout_s > 0 and self.clock.held:
            # held time: from publication to publication (a camera switched off publishes
            # nothing) until a frame comes or the wait is over
            deadline = self.clock.now_ns() + s_to_ns(timeout_s)
            while frame is None and self.clock.now_ns() < deadline:
                t_pub = self.clock.next_publication_ns
                # (the world names a publication after its time; were it not, wait it out)
                due = t_pub if t_pub > self.clock.now_ns() else deadline
                self.clock.sleep_until_ns(min(deadline, due))
                frame = self.inner.read(0.0)
        elif frame is None and timeout_s > 0:
            frame = self.inner.read(timeout_s)
        return frame

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)
