"""Choosing the formation to fly from the free-space look-ahead, with hysteresis.

The candidates are the allowed formations in the mission's order of preference, each at its
spacings from 1 down to its floor (`freespace.scales_for`): rank 0 is the preferred formation
at full spacing. The rule (docs/control.md, "Free space decides"):

- away at once, when the flying candidate will not fit the stretch ahead (`horizon_s`: it
  intrudes by more than `keep_m`, the hysteresis) and another does, unless the flying one is
  recovering (its worst intrusion is the present one: it only gets better ahead, as when the
  team forms up at the start of a path whose first metres leave the slots outside). The one
  taken is the first that fits `lasting` horizons ahead if one does, more preferred or not:
  the choice lasts rather than shrinking a step each time the stretch moves on (a wedge that
  no longer fits went to a column that fitted only 10 s instead of the smaller wedge that
  lasted, and back 5 s later). If none does, of those that fit one horizon the most
  preferred whose intrusion over the `lasting` horizons is within `closest_tol_m` of the
  least: the shape that comes closest to lasting, in one switch (before, the first that
  fitted one horizon: near the arena's edge a wide wedge went down a spacing step every half
  second, each a switch of its own);
- up (back to a more preferred candidate) only once the team has settled the last change
  (every robot on its slot: a switch costs a reshuffle, and one begun before the last one
  ended made the edge missions flap from shape to shape, never settled) and that candidate
  has fitted `lasting` horizons ahead for `hold_s` since, without a break: it then fits for
  a horizon at least, with the geometry fixed, so the choice cannot chatter faster than
  that; and only once no robot of the team is
  still in a passage the wider candidate would not fit through (closer to a wall or a
  corridor's flank than its half-width): the slots may fit ahead while the tail of a column is
  still between the walls;
- when nothing fits: hold what is flying (the refusal before take-off keeps such stretches
  shorter than `refuse_after_s`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nxtform.control.formation import FormationSpec
from nxtform.control.freespace import (
    Candidate,
    FreeSpace,
    Verdict,
    scales_for,
    target_samples,
)
from nxtform.control.reference import ReferencePath
from nxtform.geometry import Array


@dataclass(frozen=True)
class CandidateSet:
    """The candidates for a team of k robots and their slots `(S, k, 2)`, scaled."""

    candidates: tuple[Candidate, ...]
    offsets: Array

    def half_width(self, rank: int) -> float:
        """Half the lateral extent of a candidate's slots (m)."""
        return float(np.abs(self.offsets[rank, :, 1]).max())

    def rank_of(self, formation: str, scale: float) -> int:
        """The candidate's rank, or len(candidates) when it is not one (not allowed now)."""
        for c in self.candidates:
            if c.formation == formation and abs(c.scale - scale) < 1e-9:
                return c.rank
        return len(self.candidates)


def candidate_set(formations: dict[str, FormationSpec], preference: Sequence[str], k: int,
                  robot_radius: float, space: FreeSpace) -> CandidateSet:
    """Every (formation, scale) the look-ahead weighs for k robots, in order of preference."""
    cands: list[Candidate] = []
    offsets: list[Array] = []
    for name in preference:
        slots = formations[name].slots_for(k)
        for scale in scales_for(slots, robot_radius, space.params):
            cands.append(Candidate(name, float(scale), len(cands)))
            offsets.append(slots * scale)
    return CandidateSet(tuple(cands), np.stack(offsets))


class FormationChooser:
    """The look-ahead's verdicts turned into switches, with the hysteresis of the module doc."""

    def __init__(self, space: FreeSpace, path: ReferencePath) -> None:
        self.space = space
        self.path = path
        p = space.params
        # The stretch's instants after the present lie on one grid of mission time, j
        # step_s for whole j (the samples' 0.5 s spacing): a call 0.2 s after the last one
        # shares all but about one of them, and each instant is weighed once (`verdict`).
        self.step_s = p.horizon_s / (p.samples - 1)
        self._ring = p.lasting * (p.samples - 1) + 1  # instants kept: the longer stretch's
        self._weighed = np.zeros((0, self._ring))  # (S, ring): instant j's intrusion at j % ring
        self._weighed_j = np.full(self._ring, -1, dtype=np.int64)  # the j held at each column
        self._weighed_key: tuple[tuple[int, ...], bytes, bytes, int] | None = None
        self._better_since: float | None = None
        self.last: Verdict | None = None

    def _grid(self, t: float) -> tuple[int, int, int]:
        """The grid indices of the stretch after t: the first instant after t, the last
        within one horizon, and the last within `lasting` horizons."""
        p = self.space.params
        return (math.floor(t / self.step_s) + 1, math.floor((t + p.horizon_s) / self.step_s),
                math.floor((t + p.lasting * p.horizon_s) / self.step_s))

    def sample_times(self, t: float) -> Array:
        """The instants `verdict(t)` weighs: t itself, then the grid's instants up to
        `lasting` horizons ahead."""
        first, _, last = self._grid(t)
        return np.concatenate([[t], np.arange(first, last + 1) * self.step_s])

    def verdict(self, t: float, cs: CandidateSet, lost: Array | None = None) -> Verdict:
        """Every candidate weighed over the stretch from t to t + horizon_s (and over the
        `lasting` horizons): the present instant afresh, the grid's instants ahead of it each
        weighed once and kept while the candidates, the lost robots' places and the free
        space's map stay the same (before, all 41 instants were weighed at every call, the
        look-ahead's whole cost: 0.45 / 0.84 / 1.52 ms a call at 4 / 20 / 50 robots)."""
        first, last_h, last = self._grid(t)
        lost_key = b"" if lost is None else np.ascontiguousarray(lost, dtype=float).tobytes()
        key = (cs.offsets.shape, cs.offsets.tobytes(), lost_key, self.space.version)
        if key != self._weighed_key:
            self._weighed = np.zeros((len(cs.candidates), self._ring))
            self._weighed_j[:] = -1
            self._weighed_key = key
        ahead = np.arange(first, last + 1)
        cols = ahead % self._ring
        fresh = self._weighed_j[cols] != ahead
        new = ahead[fresh]
        times = np.concatenate([[t], new * self.step_s])
        intr = self.space.weigh(target_samples(self.path, times), cs.offsets, lost)  # (S, K)
        self._weighed[:, cols[fresh]] = intr[:, 1:]
        self._weighed_j[cols[fresh]] = new
        now = intr[:, 0]
        stretch = self._weighed[:, cols]
        within = ahead <= last_h
        worst = np.maximum(now, stretch[:, within].max(axis=1, initial=-np.inf))
        lasting = np.maximum(now, stretch.max(axis=1, initial=-np.inf))
        self.last = Verdict(cs.candidates, worst, now, lasting)
        return self.last

    def decide(self, t: float, cs: CandidateSet, current: Candidate | None,
               lost: Array | None = None, force: bool = False,
               robots: Array | None = None, settled: bool = True) -> Candidate | None:
        """The candidate to switch to now, or None to keep `current` (None: not a candidate,
        as after the roster or the preference changed). `force`: no hold (the operator);
        `robots` `(k, 2)`: where the team's robots are (for the rule on passages); `settled`:
        whether the team has finished the last change (no switch up before it has)."""
        v = self.verdict(t, cs, lost)
        want = v.first_fit()
        cur = len(cs.candidates) if current is None else cs.rank_of(current.formation,
                                                                    current.scale)
        if want is None or want.rank == cur:
            self._better_since = None
            return None
        known = cur < len(cs.candidates)
        # Hysteresis: the flying candidate is kept while it intrudes by no more than keep_m.
        flying_fits = known and bool(v.worst_m[cur] <= self.space.params.keep_m)
        lasting = v.first_lasting()
        if force:
            self._better_since = None
            return lasting if lasting is not None and lasting.rank < cur else want
        if not flying_fits:  # it will not fit: change at once, unless recovering
            self._better_since = None
            if known and v.worst_m[cur] <= v.now_m[cur] + 1e-9:
                return None
            if lasting is not None:
                return lasting
            return v.closest_lasting(self.space.params.closest_tol_m) or want
        if want.rank > cur or lasting is None or lasting.rank >= cur or not settled:
            self._better_since = None  # nothing better, better only briefly, or the team is
            return None  # still re-forming: wait
        if self._better_since is None:
            self._better_since = t
        if robots is not None and self.space.in_narrows(robots, cs.half_width(lasting.rank)):
            return None
        if t - self._better_since >= self.space.params.hold_s:
            self._better_since = None
            return lasting
        return None
