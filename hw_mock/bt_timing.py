"""Bluetooth timing of an NXT link: when a telegram written by the host takes effect on the brick.

Published figures (docs/nxt_protocol.md, "Bluetooth timing"): about 250 one-way messages a second
and about 13 request/reply round trips a second. The model: telegrams share one channel, each
occupying it for `msg_cost_s`; a telegram takes effect `latency_s` after it is through; a reply
leaves the brick `rtt_s` after its request entered the channel. Telegrams written back to back (less
than `burst_gap_s` apart) travel as one Bluetooth packet and take effect in the same firmware
millisecond, which is what lets UPDATE_RESET_COUNT + SETOUTPUTSTATE act as one lease renewal (a
telegram that asks for a reply is never part of a burst).
Whether one-way traffic keeps flowing while a reply is pending is not published; by default it
does (`reply_blocks_channel=False`), and with True the channel is held until the reply is out.
The channel schedules in integer nanoseconds (`nxtform.timebase`): a delivery is due at one
exact time, which the lockstep stepper steps to and compares against without rounding.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from nxtform.timebase import s_to_ns


@dataclass(frozen=True)
class BtTiming:
    """Configurable Bluetooth timing; `BtTiming.instant()` for a link with no delay at all."""

    latency_s: float = 0.015
    msg_cost_s: float = 0.004  # 250 messages a second
    rtt_s: float = 1.0 / 13.0  # 13 round trips a second
    burst_gap_s: float = 0.001
    reply_blocks_channel: bool = False

    @staticmethod
    def instant() -> BtTiming:
        """No latency, no cost: the pty at full speed (about 0.1 ms a round trip)."""
        return BtTiming(0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("latency_s", "msg_cost_s", "rtt_s", "burst_gap_s"):
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"BtTiming.{name}: expected a number >= 0, got {value!r}")


@dataclass
class Delivery:
    """A group of telegrams that take effect together at `t_effect_ns`."""

    t_effect_ns: int
    # (arrival time ns, telegram, earliest reply time ns)
    telegrams: list[tuple[int, bytes, int]] = field(default_factory=list)


class Channel:
    """Schedules telegrams through the channel: returns their effect and reply times (ns)."""

    def __init__(self, timing: BtTiming) -> None:
        self.timing = timing
        self.cost_ns = s_to_ns(timing.msg_cost_s)
        self.latency_ns = s_to_ns(timing.latency_s)
        self.reply_ns = max(s_to_ns(timing.rtt_s), self.cost_ns + self.latency_ns)
        self.burst_gap_ns = s_to_ns(timing.burst_gap_s)
        self.free_at_ns = 0
        self.last_arrival_ns: int | None = None
        self.open: Delivery | None = None

    def admit(self, t_arrival_ns: int, telegram: bytes, wants_reply: bool
              ) -> tuple[Delivery, int]:
        """Place one telegram; returns its delivery (maybe shared with its burst) and reply
        time."""
        start = max(t_arrival_ns, self.free_at_ns)
        self.free_at_ns = start + self.cost_ns
        t_effect = self.free_at_ns + self.latency_ns
        reply_at = start + self.reply_ns
        if wants_reply and self.timing.reply_blocks_channel:
            self.free_at_ns = max(self.free_at_ns, reply_at)
        # A request does not ride in a burst of commands: it is its own message.
        burst = (self.open is not None and not wants_reply and self.last_arrival_ns is not None
                 and t_arrival_ns - self.last_arrival_ns <= self.burst_gap_ns)
        self.last_arrival_ns = t_arrival_ns
        if burst and self.open is not None:
            self.open.t_effect_ns = max(self.open.t_effect_ns, t_effect)
            self.open.telegrams.append((t_arrival_ns, telegram, reply_at))
            return self.open, reply_at
        self.open = Delivery(t_effect, [(t_arrival_ns, telegram, reply_at)])
        return self.open, reply_at

    def close_burst(self) -> None:
        """No more telegrams join the open delivery (it is being delivered or was lost)."""
        self.open = None
