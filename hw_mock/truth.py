"""True contacts between robots over a run's pose samples (the world's own figures)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def contact_summary(poses: Sequence[np.ndarray], radius: np.ndarray) -> dict[str, Any]:
    """Robot-robot contacts begun (pairs closer than the sum of their radii) and the smallest
    centre distance over a sequence of pose samples."""
    n = len(radius)
    if n < 2 or not poses:
        return {"collisions": 0, "min_pair_distance_m": None}
    iu = np.triu_indices(n, 1)
    reach = (radius[:, None] + radius[None, :])[iu]
    xy = np.stack(poses)[:, :, :2]
    d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)[:, iu[0], iu[1]]
    contact = d < reach
    began = contact[1:] & ~contact[:-1]
    return {"collisions": int(began.sum() + contact[0].sum()),
            "min_pair_distance_m": float(d.min())}
