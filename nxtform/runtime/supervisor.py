"""The supervisor: turns the mission into slot references each tick, and keeps the team whole.

It decides who is in the formation (a robot unseen for `lost_after_s` is dropped and the rest
re-form with one slot fewer; one seen again for `rejoin_after_s` is taken back), which shape
is in force and at what spacing (the free-space look-ahead, `nxtform.control.freespace` and
`nxtform.control.choice`: the first of the allowed formations, in order of preference, whose
slots fit the stretch of path ahead, scaled down to a floor before the next is tried; the
operator's `switch` puts a formation first), and which robot takes which slot (an optimal
assignment on squared travel, made again at every change). Each change is a transition whose
completion time (every robot within `settle_tol_m` of its slot) the summary reports; a switch
of formation or of spacing is one, its detail naming the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.assignment import assign_slots
from nxtform.control.choice import CandidateSet, FormationChooser, candidate_set
from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.freespace import Candidate, FreeSpace, FreeSpaceParams
from nxtform.control.reference import ReferencePath, TargetState
from nxtform.geometry import Array


@dataclass
class Transition:
    """A change of shape or roster: when it was decided and when the team had settled."""

    kind: str  # "switch" or "recovery" (after a robot was lost) or "rejoin"
    t_start: float
    detail: str
    t_done: float | None = None

    @property
    def duration(self) -> float | None:
        return None if self.t_done is None else self.t_done - self.t_start


class Supervisor:
    """Formation, roster and slot assignment over time; robot i's slot offset is offsets[i]."""

    def __init__(
        self,
        path: ReferencePath,
        formations: dict[str, FormationSpec],
        formation: str,
        n: int,
        arena: ArenaConfig | None = None,
        corridor_formation: str = "column",
        robot_radius: float = 0.09,
        lost_after_s: float = 0.5,
        rejoin_after_s: float = 1.0,
        settle_tol_m: float = 0.02,
        preference: Sequence[str] = (),
        freespace: FreeSpaceParams | None = None,
    ) -> None:
        self.path = path
        self.formations = formations
        self.planned = formation
        self.current = formation
        self.scale = 1.0
        self.n = n
        self.arena = arena
        self.preference = allowed_order(formation, preference or (corridor_formation,))
        self.robot_radius = robot_radius
        self.lost_after_s = lost_after_s
        self.rejoin_after_s = rejoin_after_s
        self.settle_tol_m = settle_tol_m
        self.present = np.ones(n, dtype=bool)
        self.offsets = formations[formation].slots_for(n).copy()
        self.transitions: list[Transition] = []
        self._unseen_since = np.full(n, np.nan)
        self._seen_since = np.zeros(n)
        self._last_poses: Array | None = None
        self._assigned_once = False
        self._space = (FreeSpace(arena, robot_radius, freespace) if arena is not None
                       else None)
        self._chooser = (FormationChooser(self._space, path) if self._space is not None
                         else None)
        self._cands: CandidateSet | None = None
        self._cands_key: tuple[int, tuple[str, ...]] | None = None
        self._next_look = -np.inf
        self._forced = False

    @property
    def active(self) -> Array:
        """Robots in the formation now (present in the roster)."""
        return self.present

    def target(self, t: float) -> TargetState:
        return self.path.state(t)

    def references(self, t: float) -> Array:
        """Slot references `(N, 5)` at mission time t (absent robots keep their last slot)."""
        return slot_states(self.path.state(t), self.offsets)

    def switch(self, formation: str) -> None:
        """The operator asks for another formation: it goes first in the order of preference
        and takes effect at the next update (at a smaller spacing if its own does not fit)."""
        if formation not in self.formations:
            raise KeyError(formation)
        self.planned = formation
        self.preference = allowed_order(formation, self.preference)
        self._forced = True

    def update(self, t: float, poses: Array, valid: Array) -> None:
        """Roster, shape and assignment for this tick, from the poses the loop has."""
        self._last_poses = poses
        changes: list[tuple[str, str]] = []
        unseen = ~valid
        self._unseen_since = np.where(
            unseen, np.where(np.isnan(self._unseen_since), t, self._unseen_since), np.nan
        )
        self._seen_since = np.where(valid, np.minimum(self._seen_since, t), np.inf)
        lost = self.present & unseen & (t - self._unseen_since >= self.lost_after_s)
        back = ~self.present & valid & (t - self._seen_since >= self.rejoin_after_s)
        if lost.any():
            self.present &= ~lost
            changes.append(("recovery", "lost " + ",".join(map(str, np.nonzero(lost)[0]))))
        if back.any():
            self.present |= back
            changes.append(("rejoin", "back " + ",".join(map(str, np.nonzero(back)[0]))))
        shape = self._choose(t, poses, roster_changed=bool(changes))
        if shape is not None:
            changes.append(("switch", shape))
        if changes or not self._assigned_once:
            self._assign(t, poses)
            for kind, detail in changes:
                self.transitions.append(Transition(kind, t, detail))
        self._check_settled(t, poses)

    def _choose(self, t: float, poses: Array, roster_changed: bool) -> str | None:
        """The look-ahead (every `period_s`, or at once after a change): the new shape's
        description when the formation or its spacing changes now, else None."""
        forced, self._forced = self._forced, False
        k = int(self.present.sum())
        if self._chooser is None or k == 0:
            want = None if self.planned == self.current else Candidate(self.planned, 1.0, 0)
            return self._apply(want, "operator") if want is not None else None
        if not (forced or roster_changed or t >= self._next_look):
            return None
        assert self._space is not None
        self._next_look = t + self._space.params.period_s
        cs = self._candidate_set(k)
        lost = poses[~self.present, :2] if k < self.n else None
        want = self._chooser.decide(t, cs, Candidate(self.current, self.scale, -1), lost,
                                    force=forced, robots=poses[self.present, :2])
        if want is None and forced and self.current != self.planned:
            want = Candidate(self.planned, 1.0, 0)  # nothing fits: the operator's word holds
        if want is None:
            return None
        return self._apply(want, "operator" if forced else "look-ahead")

    def _apply(self, want: Candidate, reason: str) -> str | None:
        """Take `want` as the shape in force; its description, or None when it is the same."""
        if want.formation == self.current and abs(want.scale - self.scale) < 1e-9:
            return None
        detail = (f"{self.current}@{self.scale:.2f} -> {want.formation}@{want.scale:.2f} "
                  f"({reason})")
        self.current, self.scale = want.formation, want.scale
        return detail

    def _candidate_set(self, k: int) -> CandidateSet:
        key = (k, tuple(self.preference))
        if self._cands is None or self._cands_key != key:
            assert self._space is not None
            self._cands = candidate_set(self.formations, self.preference, k, self.robot_radius,
                                        self._space)
            self._cands_key = key
        return self._cands

    def _assign(self, t: float, poses: Array) -> None:
        idx = np.nonzero(self.present)[0]
        self._assigned_once = True
        if len(idx) == 0:
            return
        slots = self.formations[self.current].slots_for(len(idx)) * self.scale
        world = slot_states(self.path.state(t), slots)[:, :2]
        choice = assign_slots(poses[idx, :2], world)
        self.offsets[idx] = slots[choice]

    def _check_settled(self, t: float, poses: Array) -> None:
        pending = [tr for tr in self.transitions if tr.t_done is None]
        if not pending:
            return
        refs = self.references(t)
        err = np.hypot(poses[:, 0] - refs[:, 0], poses[:, 1] - refs[:, 1])
        if np.all(err[self.present] < self.settle_tol_m):
            for tr in pending:
                tr.t_done = t


def allowed_order(first: str, rest: Sequence[str]) -> list[str]:
    """The order of preference: `first`, then the others in their order, each once."""
    return list(dict.fromkeys((first, *rest)))


def transition_summary(transitions: list[Transition]) -> dict[str, list]:
    """Durations by kind, for summary.json (None where the team never settled); a switch is
    one of formation or of spacing (the look-ahead's or the operator's), listed with its time
    and reason in `formation_switches`."""
    out: dict[str, list] = {"switch_time_s": [], "recovery_time_s": [],
                            "formation_switches": []}
    for tr in transitions:
        key = "switch_time_s" if tr.kind == "switch" else "recovery_time_s"
        if tr.kind == "rejoin":
            continue
        out[key].append(None if tr.duration is None else round(tr.duration, 3))
        if tr.kind == "switch":
            out["formation_switches"].append({"t_s": round(tr.t_start, 3), "detail": tr.detail})
    return out


def finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else x
