"""The world's regular schedules as integer grids: camera frames and true-pose samples.

A grid is t0 + k * period in integer nanoseconds (`nxtform.timebase`): "when is frame k" and
"is it due at t" are integer arithmetic and integer comparisons, so the world's stepper and the
controller that holds its clock, given the same integers, get the same answers at any start time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Grid:
    """Instants t0_ns + k * period_ns, k an integer."""

    t0_ns: int
    period_ns: int

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"grid: period must be > 0 ns, got {self.period_ns}")

    def at(self, k: int) -> int:
        """The k-th instant (ns)."""
        return self.t0_ns + k * self.period_ns

    def first_after(self, t_ns: int) -> int:
        """The index of the first instant strictly after t_ns."""
        return (t_ns - self.t0_ns) // self.period_ns + 1
