"""Predict poses forward from their capture time to when a command will act, from the commands
already sent: the camera sees the past, the motors act in the future."""

from __future__ import annotations

import numpy as np

from nxtform.geometry import Array, integrate_unicycle


class CommandPredictor:
    """Keeps the last commands `(t_effective, v, w)` and integrates poses across them."""

    def __init__(self, n: int, history: int = 64) -> None:
        self.t = np.full(history, -np.inf)
        self.v = np.zeros((history, n))
        self.w = np.zeros((history, n))
        self._i = 0

    def record(self, t_effective: float, v: Array, w: Array) -> None:
        """A command that takes effect at t_effective and holds until the next one."""
        self.t[self._i] = t_effective
        self.v[self._i] = v
        self.w[self._i] = w
        self._i = (self._i + 1) % len(self.t)

    def predict(self, poses: Array, t_from: float, t_to: float) -> Array:
        """Poses at t_to, from poses at t_from, assuming each robot followed its commands."""
        if t_to <= t_from:
            return poses.copy()
        order = np.argsort(self.t)
        times = self.t[order]
        ends = np.append(times[1:], np.inf)
        out = poses.copy()
        # Only the commands in force somewhere in [t_from, t_to]: a handful, not the history.
        for k in range(int(np.searchsorted(ends, t_from, side="right")), len(times)):
            a, b = max(times[k], t_from), min(ends[k], t_to)
            if a >= t_to:
                break
            if b > a and np.isfinite(times[k]):
                out = integrate_unicycle(out, self.v[order[k]], self.w[order[k]], b - a)
        return out
