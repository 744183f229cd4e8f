"""Bluetooth timing of an NXT link: when a telegram written by the host takes effect on the brick.

Published figures (NXT_FACTS.md, "Timing"): about 250 one-way messages a second and about 13
request/reply round trips a second. The model: telegrams share one channel, each occupying it for
`msg_cost_s`; a telegram takes effect `latency_s` after it is through; a reply leaves the brick
`rtt_s` after its request entered the channel. Telegrams written back to back (less than
`burst_gap_s` apart) travel as one Bluetooth packet and take effect in the same firmware
millisecond, which is what lets UPDATE_RESET_COUNT + SETOUTPUTSTATE act as one lease renewal
(a telegram that asks for a reply is never part of a burst).
Whether one-way traffic keeps flowing while a reply is pending is not published; by default it
does (`reply_blocks_channel=False`), and with True the channel is held until the reply is out.
"""

from __future__ import annotations

from dataclasses import dataclass, field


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
    """A group of telegrams that take effect together at `t_effect`."""

    t_effect: float
    # (arrival time, telegram, earliest reply time)
    telegrams: list[tuple[float, bytes, float]] = field(default_factory=list)


@dataclass
class Channel:
    """Schedules telegrams through the channel: returns their effect and reply times."""

    timing: BtTiming
    free_at: float = 0.0
    last_arrival: float = -1.0
    open: Delivery | None = None

    def admit(self, t_arrival: float, telegram: bytes, wants_reply: bool) -> tuple[Delivery, float]:
        """Place one telegram; returns its delivery (maybe shared with its burst) and reply time."""
        tm = self.timing
        start = max(t_arrival, self.free_at)
        self.free_at = start + tm.msg_cost_s
        t_effect = self.free_at + tm.latency_s
        reply_at = start + max(tm.rtt_s, tm.msg_cost_s + tm.latency_s)
        if wants_reply and tm.reply_blocks_channel:
            self.free_at = max(self.free_at, reply_at)
        # A request does not ride in a burst of commands: it is its own message.
        burst = (self.open is not None and not wants_reply
                 and t_arrival - self.last_arrival <= tm.burst_gap_s)
        self.last_arrival = t_arrival
        if burst and self.open is not None:
            self.open.t_effect = max(self.open.t_effect, t_effect)
            self.open.telegrams.append((t_arrival, telegram, reply_at))
            return self.open, reply_at
        self.open = Delivery(t_effect, [(t_arrival, telegram, reply_at)])
        return self.open, reply_at

    def close_burst(self) -> None:
        """No more telegrams join the open delivery (it is being delivered or was lost)."""
        self.open = None
