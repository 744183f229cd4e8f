"""The deadlock rule's tick for a small team (`deadlock._small_stalled`, Python floats, up to
SMALL_TEAM robots) gives the numpy rule's states bit for bit, over ticks: robots calm, on
their reference, progressing and stalled, not watched, routed (never at their reference),
with a NaN distance."""

import numpy as np
import pytest

from nxtform.control import deadlock
from nxtform.control.deadlock import DeadlockParams, stalled


@pytest.mark.parametrize("seed", range(3))
def test_small_stalled_equals_the_numpy_rule(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    params = DeadlockParams()
    for _ in range(200):
        n = int(rng.integers(1, deadlock.SMALL_TEAM + 1))
        best, t_best = np.full(n, np.inf), np.zeros(n)
        state = {"small": (best, t_best), "numpy": (best.copy(), t_best.copy())}
        for k in range(60):  # ticks of 0.1 s: windows of 4 s run out
            t = 0.1 * k
            err = np.abs(rng.normal(0.3, 0.1, n)) * rng.choice([0.0, 1.0, 1.0], n)
            if rng.random() < 0.05:
                err[0] = np.nan
            watched = rng.random(n) < 0.9
            routed = rng.random(n) < 0.3 if k % 2 else None
            got = stalled(err, *state["small"], t, watched, params, routed)
            with monkeypatch.context() as m:
                m.setattr(deadlock, "SMALL_TEAM", 0)
                want = stalled(err, *state["numpy"], t, watched, params, routed)
            for a, b in zip(got, want, strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
            state = {"small": got[1:], "numpy": want[1:]}
