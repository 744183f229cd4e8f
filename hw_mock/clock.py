"""The world's time: wall time while the world runs free, held by a controller in lockstep.

Kept as integer nanoseconds (`nxtform.timebase`): on held time the order of frames, truth
samples and brick deliveries is decided by comparing these integers, on both sides of the
control socket, so it has one answer whatever the start time. `now()` is the same time in
seconds, for the physics and for reports.

Free-running (the default, and whenever no controller holds the clock) the world's time is
`time.monotonic_ns() + offset`: offset 0 unless the world was started at another time
(`start_ns`, for tests of long uptimes), so a world started by hand and a controller on real
time read the same clock. In lockstep (`nxtform fly --dry-run --fast`) the controller holds the
clock: time stands still while the controller computes and moves only when it asks the world to
advance, as fast as the machine goes. Handing the clock back sets the offset so that time goes
on from where lockstep left it: never a jump backwards, whichever way the two clocks drifted.
"""

from __future__ import annotations

import threading
import time

from nxtform.timebase import ns_to_s


class WorldClock:
    """`now_ns()` / `now()` for every part of the world: the physics, the bricks, the camera."""

    def __init__(self, start_ns: int | None = None, held: bool = False) -> None:
        now = time.monotonic_ns()
        start = now if start_ns is None else int(start_ns)
        self._offset_ns = start - now
        # the time in lockstep, None when free-running; `held`: from the start, exactly at it,
        # so that nothing happens before a controller moves it (a --fast run the same each time)
        self._held_ns: int | None = start if held else None
        # Held by whoever moves the world: the free-running threads while they advance it, the
        # lockstep stepper while it steps; `hold` and `release` take it to switch cleanly.
        self.mutex = threading.RLock()
        # Set while the clock runs free: the free-running threads wait on it while it is held
        # rather than wake every few ms for nothing (each wake takes the GIL from the stepper).
        self._free = threading.Event()
        if self._held_ns is None:
            self._free.set()

    def now_ns(self) -> int:
        held = self._held_ns
        return time.monotonic_ns() + self._offset_ns if held is None else held

    def now(self) -> float:
        return ns_to_s(self.now_ns())

    @property
    def held(self) -> bool:
        """True while a controller holds the clock (lockstep)."""
        return self._held_ns is not None

    def wait_free(self, timeout_s: float) -> bool:
        """Wait (at most `timeout_s`) until the clock runs free; True if it does."""
        return self._free.wait(timeout_s)

    def hold(self) -> int:
        """Stop time where it is (the controller takes the clock); returns that time (ns)."""
        with self.mutex:
            if self._held_ns is None:
                self._held_ns = time.monotonic_ns() + self._offset_ns
            self._free.clear()
            return self._held_ns

    def set_ns(self, t_ns: int) -> None:
        """Move held time forward to `t_ns` (the stepper, as it advances the world)."""
        with self.mutex:
            if self._held_ns is None:
                raise RuntimeError("world clock: set_ns() while free-running")
            self._held_ns = max(self._held_ns, int(t_ns))

    def release(self) -> int:
        """Let time run on from the held time (the controller hands the clock back); ns."""
        with self.mutex:
            if self._held_ns is not None:
                self._offset_ns = self._held_ns - time.monotonic_ns()
                self._held_ns = None
            self._free.set()
            return self.now_ns()
