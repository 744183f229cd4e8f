"""Optimal robot-to-slot assignment: which robot takes which formation slot.

When a formation starts, changes shape or loses a robot, each robot should go to the slot that
keeps the team's total travel small; a fixed robot-to-slot order makes robots cross each other's
paths. `assign_slots` solves the linear assignment problem on squared distances (the Hungarian
method through scipy's `linear_sum_assignment`), which also discourages one very long trip more
than plain distances would. With fewer robots than slots (robots lost), the spare slots are the
ones left empty; more robots than slots is an error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from nxtform.geometry import Array


def assign_slots(positions: Array, slots_world: Array) -> NDArray[np.int64]:
    """Slot index `(N,)` for each robot, minimising the sum of squared robot-to-slot distances.

    `positions` `(N, 2)` robot positions and `slots_world` `(M, 2)` slot positions, both in the
    world frame, with M >= N. Every robot gets a distinct slot; when M > N, M - N slots stay
    free. Raises ValueError for M < N, for wrong shapes or for non-finite coordinates.
    """
    p = np.asarray(positions, dtype=float)
    s = np.asarray(slots_world, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"expected (N, 2) positions and (M, 2) slots, got {p.shape} and {s.shape}")
    n, m = len(p), len(s)
    if n > m:
        raise ValueError(f"{n} robots but only {m} slots: every robot needs a slot")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(s))):
        raise ValueError("positions and slots must be finite")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    # scipy.optimize takes 0.3-0.4 s to import: loaded at the first assignment (a run loads it
    # on a thread while its devices connect, `nxtform.runtime.preload`), not with the module.
    from scipy.optimize import linear_sum_assignment

    diff = p[:, None, :] - s[None, :, :]
    cost = np.einsum("ijk,ijk->ij", diff, diff)
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(n, dtype=np.int64)
    out[rows] = cols
    return out
