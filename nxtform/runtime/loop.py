"""A fixed-rate loop on an injectable clock, with tick timing statistics.

`RealClock` runs on `time.monotonic()` for hardware and real-time dry runs; `SimClock` jumps
straight to each deadline (and lets a simulated world catch up), for tests and fast dry runs.
The loop never bursts to catch up: a tick that overruns its period is counted as a deadline
miss and the next tick starts on the next free slot of the grid.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class Clock(Protocol):
    """Where the loop gets the time and how it waits."""

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class RealClock:
    """Wall time: `time.monotonic()`, the one clock of every frame and command."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class SimClock:
    """Simulated time that moves only when the loop waits; `on_advance(t)` steps the world."""

    def __init__(self, t0: float = 0.0, on_advance: Callable[[float], None] | None = None):
        self.t = t0
        self.on_advance = on_advance

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            if self.on_advance is not None:
                self.on_advance(t)
            self.t = t


@dataclass
class LoopStats:
    """Timing of a run: tick durations are wall time spent in the tick function."""

    period_s: float
    ticks: int = 0
    deadline_misses: int = 0
    skipped_slots: int = 0
    durations_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)
    t_start: float = math.nan
    t_end: float = math.nan

    def summary(self, skip_first: int = 0) -> dict[str, float]:
        d = np.asarray(self.durations_s[skip_first:] or [0.0]) * 1e3
        late = np.asarray(self.lateness_s[skip_first:] or [0.0]) * 1e3
        span = self.t_end - self.t_start
        return {
            "ticks": self.ticks,
            "loop_rate_hz": (self.ticks - 1) / span if self.ticks > 1 and span > 0 else 0.0,
            "deadline_misses": self.deadline_misses,
            "tick_p50_ms": float(np.percentile(d, 50)),
            "tick_p99_ms": float(np.percentile(d, 99)),
            "tick_max_ms": float(d.max()),
            "jitter_p99_ms": float(np.percentile(late, 99)),
        }


class FixedRateLoop:
    """Calls `tick(t)` at `rate_hz` on `clock` until `tick` returns False or time is up."""

    def __init__(self, rate_hz: float, clock: Clock, wall: Callable[[], float] = time.perf_counter):
        if not rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.wall = wall
        self.stats = LoopStats(self.period)
        self.stop_requested = False

    def stop(self) -> None:
        """Ask the loop to end after the current tick (safe from another thread)."""
        self.stop_requested = True

    def run(self, tick: Callable[[float], bool], duration_s: float | None = None) -> LoopStats:
        st = self.stats
        t0 = self.clock.now()
        st.t_start = t0
        k = 0
        while not self.stop_requested:
            deadline = t0 + k * self.period
            if duration_s is not None and deadline - t0 > duration_s + 1e-9:
                break
            self.clock.sleep_until(deadline)
            now = self.clock.now()
            st.lateness_s.append(max(0.0, now - deadline))
            w0 = self.wall()
            keep_going = tick(now)
            st.durations_s.append(self.wall() - w0)
            st.ticks += 1
            st.t_end = now
            if not keep_going:
                break
            # The next slot: k + 1, unless this tick ran past it (then skip, never burst).
            after = self.clock.now()
            next_k = k + 1
            if after > t0 + next_k * self.period:
                st.deadline_misses += 1
                behind = math.floor((after - t0) / self.period) + 1
                st.skipped_slots += behind - next_k
                next_k = behind
            k = next_k
        return st
