"""The refusal before take-off: a mission that no allowed formation can fly is not flown.

The free-space test of the look-ahead (`nxtform.control.freespace`) over the whole mission:
at every `STEP_S` of the path, is there an allowed formation, at some spacing down to its floor,
whose slots are all in free space? A stretch with none longer than `refuse_after_s` (the team
forming up at the start of a path may take a moment; slots that stay off the arena for a
stretch do not) is refused with one line: the formations tried, where (time, arc length and
the target's position) and by how much the closest candidate is outside (metres).
"""

from __future__ import annotations

import numpy as np

from nxtform.control.choice import candidate_set
from nxtform.control.freespace import FreeSpace, arc_lengths, target_samples
from nxtform.errors import ConfigError
from nxtform.geometry import Array
from nxtform.scenario.scenario import Scenario

STEP_S = 0.25  # the look-ahead's samples are 0.5 s apart; the check is finer


def longest_unfit(intrusion: Array, times: Array) -> tuple[int, int] | None:
    """The longest run of samples `[i, j)` where every candidate intrudes (`(S, K)` > 0)."""
    bad = np.all(intrusion > 0.0, axis=0)
    if not bad.any():
        return None
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    span = times[np.minimum(ends, len(times) - 1)] - times[starts]
    k = int(np.argmax(span))
    return int(starts[k]), int(ends[k])


def check_flyable(s: Scenario) -> None:
    """ConfigError (one line, exit 2) when no allowed formation fits a stretch of the path
    longer than `refuse_after_s`: slots off the arena or in walls, with no alternative."""
    space = FreeSpace(s.arena, float(s.radius.max()))
    allowed = s.preference or (s.formation,)
    cs = candidate_set(s.formations, allowed, s.n, float(s.radius.max()), space)
    times = np.arange(0.0, s.duration_s + STEP_S / 2, STEP_S)
    targets = target_samples(s.path, times)
    intr = space.weigh(targets, cs.offsets)  # (S, K)
    run = longest_unfit(intr, times)
    if run is None:
        return
    i, j = run
    if times[min(j, len(times) - 1)] - times[i] <= space.params.refuse_after_s:
        return
    best = intr[:, i:j].min(axis=0)  # the closest candidate at each sample of the stretch
    k = i + int(np.argmax(best))
    c = cs.candidates[int(np.argmin(intr[:, k]))]
    arc = arc_lengths(targets)
    raise ConfigError(
        f"{s.source}: formations: none of {', '.join(allowed)} fits for {n_robots(s)} from "
        f"t={times[i]:.1f} s to {times[min(j, len(times) - 1)]:.1f} s; worst at t={times[k]:.1f}"
        f" s (path arc {arc[k]:.2f} m, target at ({targets[k, 0]:.2f}, {targets[k, 1]:.2f})): "
        f"the closest, {c.formation} at {c.scale:.2f} of its spacing, has a slot "
        f"{float(intr[c.rank, k]):.2f} m outside the free space (the arena's edge or a wall, "
        f"less a robot's radius and {space.params.margin_m:.2f} m); allow another formation "
        "(formations: [...]) or fewer robots")


def n_robots(s: Scenario) -> str:
    return f"{s.n} robot" + ("s" if s.n != 1 else "")
