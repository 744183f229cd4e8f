"""A brick agent on held time (`fly --dry-run --fast --agents N`): its links' clock, moved by
the controller's clock ops, and the answer to each op (what the links wrote).

The controller holds the world's clock (`nxtform.simlink.lockstep`): before the world moves, it
must know how many telegrams every link wrote, and each link must stamp what the world then
delivers with the time the world moves to. Its own links read its clock directly; an agent's
are in another process, so the controller says the time in integer ns with each op (`wire.
ClockOp`, on the command key, in order with the commands) and the agent answers once its links
have written what they were handed (`wire.held_key`). Between ops the agent's clock stands.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from nxtform.agents import wire
from nxtform.drive.nxt_link import LinkSet, settle_links

# How long (wall time) an op waits for the agent's connecting links to settle: as the
# controller waits for its own (`nxtform.simlink.lockstep.CONNECT_WAIT_S`).
SETTLE_WAIT_S = 1.5


class AgentClock:
    """The agent's links' clock (integer ns): the host's monotonic clock plus an offset (the
    world's free clock in a dry run after held time), or the time the controller holds."""

    def __init__(self) -> None:
        self._held_ns: int | None = None
        self._offset_ns = 0

    @property
    def held(self) -> bool:
        return self._held_ns is not None

    def now_ns(self) -> int:
        held = self._held_ns
        return held if held is not None else time.monotonic_ns() + self._offset_ns

    def hold(self, t_ns: int) -> None:
        """Stand at t_ns (never back: a late op of an earlier time leaves it where it is)."""
        held = self._held_ns
        self._held_ns = t_ns if held is None else max(held, t_ns)

    def run_free(self, t_ns: int) -> None:
        """Run on from t_ns, the world's time now, at the rate of the host's clock."""
        self._offset_ns = t_ns - time.monotonic_ns()
        self._held_ns = None


def act(op: wire.ClockOp, links: LinkSet, clock: AgentClock,
        pending: Callable[[], Mapping[str, int]] | None = None) -> dict[str, int]:
    """Carry out one clock op on the agent's links; returns the telegrams each up link has
    written on its session (after what it was handed), as `LinkSet.flush` counts them. The
    links of an agent over a world held from its start begin at the first `hold`. With
    `pending` (what each brick has read and not answered: the world's, in a dry run) the
    links are settled before time moves and after, as the controller settles its own
    (`nxt_link.settle_links`): what a link does of its own falls at the same held times in
    every run."""
    if op.op == "hold":
        links.pace_by_commands(True)  # from now a link writes only in a command's turn
    wrote = links.flush()
    if op.op == "free":
        clock.run_free(op.t_ns)
        links.pace_by_commands(False)
        return wrote
    if op.op == "flush" and pending is not None:  # before time moves from where it stands
        settle_links(links, clock.now_ns(), pending, SETTLE_WAIT_S)
    clock.hold(op.t_ns)
    if op.op == "flush" and pending is not None:
        # at the time it moves to, before the world's barrier reads the bricks: what falls
        # due by then (a retry to connect) is done, its request at its brick, in every run
        # (`LockstepClock._step`, the controller's own links)
        settle_links(links, clock.now_ns(), pending, SETTLE_WAIT_S)
    if op.op == "hold":
        links.start()  # (started already: nothing)
    elif op.op == "settle" and pending is not None:  # after it moved: what it delivered
        settle_links(links, clock.now_ns(), pending, SETTLE_WAIT_S)
    elif op.op == "restart":
        links.restart_schedule(op.t_ns)
    return wrote


def answer(agent: str, seq: int, op: wire.ClockOp, wrote: dict[str, int], links: LinkSet
           ) -> dict[str, Any]:
    """The body of the answer to `op`: the telegrams written and every link's state."""
    return {"v": wire.PROTOCOL, "agent": agent, "seq": seq, "of": op.seq, "op": op.op,
            "t_ns": op.t_ns, "telegrams": wrote,
            "links": {link.name: link.state for link in links}}
