"""Time as integer nanoseconds: the one exact base for schedules shared between processes.

Two processes that each compute "when is frame k published" in floating point can disagree by
an ulp (addition is not associative), and a comparison of the two for order then flips with
the start time: the bug this module exists against. So every time that crosses a process
boundary or decides the order of events on held time is an `int` of nanoseconds, computed with
integer arithmetic on integers both sides were given; floats (seconds) are derived from it, the
same way everywhere (`ns_to_s`), for physics and for reports, and never compared across sides.
"""

from __future__ import annotations

from decimal import Decimal, InvalidOperation

NS_PER_S = 1_000_000_000


def ns_to_s(t_ns: int) -> float:
    """Seconds, correctly rounded (int / int true division rounds once)."""
    return t_ns / NS_PER_S


def s_to_ns(seconds: float) -> int:
    """The nearest nanosecond of a duration or time given in seconds (a config value)."""
    return round(seconds * NS_PER_S)


def parse_s_ns(text: str) -> int:
    """Exact nanoseconds of a decimal number of seconds written in text ("2444.2" is
    2_444_200_000_000, with no binary rounding on the way); ValueError if it is not one."""
    try:
        value = Decimal(text.strip()) * NS_PER_S
    except InvalidOperation:
        raise ValueError(f"expected a number of seconds, got {text!r}") from None
    if not value.is_finite():
        raise ValueError(f"expected a finite number of seconds, got {text!r}")
    return int(value.to_integral_value())


def period_ns(rate_hz: float) -> int:
    """The period of a rate, to the nanosecond: the one formula for every grid of the run."""
    if not rate_hz > 0:
        raise ValueError(f"expected a rate > 0 Hz, got {rate_hz!r}")
    return round(NS_PER_S / rate_hz)
