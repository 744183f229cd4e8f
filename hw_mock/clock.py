"""The world's time: wall time while the world runs free, held by a controller in lockstep.

Free-running (the default, and whenever no controller holds the clock) the world's time is
`time.monotonic() + offset`, so a world started by hand and a controller on real time read the
same clock. In lockstep (`nxtform fly --dry-run --fast`) the controller holds the clock: time
stands still while the controller computes and moves only when it asks the world to advance, as
fast as the machine goes. Handing the clock back sets the offset so that time goes on from where
lockstep left it: never a jump backwards, whichever way the two clocks drifted apart.
"""

from __future__ import annotations

import threading
import time


class WorldClock:
    """`now()` for every part of the world: the physics, the bricks' firmware, the camera."""

    def __init__(self, t0: float | None = None) -> None:
        self._offset = 0.0 if t0 is None else t0 - time.monotonic()
        self._held: float | None = None  # the time in lockstep, None when free-running
        # Held by whoever moves the world: the free-running threads while they advance it, the
        # lockstep stepper while it steps; `hold` and `release` take it to switch cleanly.
        self.mutex = threading.RLock()

    def now(self) -> float:
        held = self._held
        return time.monotonic() + self._offset if held is None else held

    @property
    def held(self) -> bool:
        """True while a controller holds the clock (lockstep)."""
        return self._held is not None

    def hold(self) -> float:
        """Stop time where it is (the controller takes the clock); returns that time."""
        with self.mutex:
            if self._held is None:
                self._held = time.monotonic() + self._offset
            return self._held

    def set(self, t: float) -> None:
        """Move held time forward to `t` (the stepper, as it advances the world)."""
        with self.mutex:
            if self._held is None:
                raise RuntimeError("world clock: set() while free-running")
            self._held = max(self._held, float(t))

    def release(self) -> float:
        """Let time run on from the held time (the controller hands the clock back)."""
        with self.mutex:
            if self._held is not None:
                self._offset = self._held - time.monotonic()
                self._held = None
            return self.now()
