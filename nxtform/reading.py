"""`PoseReading`: what a pose source gives the flight each tick (the tracker, or true poses)."""

from __future__ import annotations

from dataclasses import dataclass

from nxtform.geometry import Array


@dataclass
class PoseReading:
    """Poses `(N, 3)` as measured at `t_capture`; `valid` marks robots seen recently enough."""

    poses: Array
    t_capture: float
    valid: Array
