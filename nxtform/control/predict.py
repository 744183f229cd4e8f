"""Predict poses forward from their capture time to when a command will act, from the commands
already sent: the camera sees the past, the motors act in the future."""

from __future__ import annotations

import math

import numpy as np

from nxtform.geometry import Array, integrate_unicycle


class CommandPredictor:
    """Keeps the last commands `(t_effective, v, w)` and integrates poses across them."""

    def __init__(self, n: int, history: int = 64) -> None:
        self.t = np.full(history, -np.inf)
        self.v = np.zeros((history, n))
        self.w = np.zeros((history, n))
        self._i = 0
        # The times again as Python floats, and whether they were recorded in increasing
        # order (the loop's case: each tick's command acts after the last one's). Then the
        # ring's order is the time order and `predict` walks back from the newest command
        # instead of sorting the whole history (its numpy calls were most of its cost at a
        # handful of robots); otherwise it sorts, as it always did.
        self._times: list[float] = [-math.inf] * history
        self._in_order = True

    def record(self, t_effective: float, v: Array, w: Array) -> None:
        """A command that takes effect at t_effective and holds until the next one."""
        t = float(t_effective)
        if not t > self._times[self._i - 1]:
            self._in_order = False
        self.t[self._i] = t
        self._times[self._i] = t
        self.v[self._i] = v
        self.w[self._i] = w
        self._i = (self._i + 1) % len(self.t)

    def predict(self, poses: Array, t_from: float, t_to: float) -> Array:
        """Poses at t_to, from poses at t_from, assuming each robot followed its commands."""
        if t_to <= t_from:
            return poses.copy()
        if not self._in_order:
            return self._predict_sorted(poses, t_from, t_to)
        # The commands in force somewhere in [t_from, t_to], oldest first: back from the
        # newest to the one in force at t_from (or to the oldest recorded).
        times, h = self._times, len(self._times)
        ks: list[int] = []
        k = (self._i - 1) % h
        for _ in range(h):
            if times[k] == -math.inf:
                break
            ks.append(k)
            if times[k] <= t_from:
                break
            k = (k - 1) % h
        ks.reverse()
        out = poses.copy()
        for m, k in enumerate(ks):
            a = max(times[k], t_from)
            b = min(times[ks[m + 1]], t_to) if m + 1 < len(ks) else t_to
            if a >= t_to:
                break
            if b > a:
                out = integrate_unicycle(out, self.v[k], self.w[k], b - a)
        return out

    def _predict_sorted(self, poses: Array, t_from: float, t_to: float) -> Array:
        """`predict` for commands not recorded in time order: the history sorted by time."""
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
