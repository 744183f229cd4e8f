"""The supervisor: turns the mission into slot references each tick, and keeps the team whole.

It decides who is in the formation (a robot unseen for `lost_after_s` is dropped and the rest
re-form with one slot fewer; one seen again for `rejoin_after_s` is taken back), which shape
is in force (the operator's choice, or `corridor_formation` while the team is in or about to
enter a corridor it does not fit through), and which robot takes which slot (an optimal
assignment on squared travel, made again at every change). Each change is a transition whose
completion time (every robot within `settle_tol_m` of its slot) the summary reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.assignment import assign_slots
from nxtform.control.formation import FormationSpec, slot_states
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
        corridor_lookahead_s: float = 4.0,
    ) -> None:
        self.path = path
        self.formations = formations
        self.planned = formation
        self.current = formation
        self.n = n
        self.arena = arena
        self.corridor_formation = corridor_formation
        self.robot_radius = robot_radius
        self.lost_after_s = lost_after_s
        self.rejoin_after_s = rejoin_after_s
        self.settle_tol_m = settle_tol_m
        self.lookahead = np.linspace(0.0, corridor_lookahead_s, 4)
        self.present = np.ones(n, dtype=bool)
        self.offsets = formations[formation].slots_for(n).copy()
        self.transitions: list[Transition] = []
        self._unseen_since = np.full(n, np.nan)
        self._seen_since = np.zeros(n)
        self._last_poses: Array | None = None
        self._assigned_once = False
        self._corridors = (
            np.array([(c.x_min, c.y_min, c.x_max, c.y_max) for c in arena.corridors])
            if arena is not None and arena.corridors else np.zeros((0, 4))
        )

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
        """The operator asks for another formation; it takes effect at the next update."""
        if formation not in self.formations:
            raise KeyError(formation)
        self.planned = formation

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
        want = self.planned
        if self._needs_corridor_formation(t):
            want = self.corridor_formation
        if want != self.current:
            changes.append(("switch", f"{self.current} -> {want}"))
            self.current = want
        if changes or not self._assigned_once:
            self._assign(t, poses)
            for kind, detail in changes:
                self.transitions.append(Transition(kind, t, detail))
        self._check_settled(t, poses)

    def _assign(self, t: float, poses: Array) -> None:
        idx = np.nonzero(self.present)[0]
        self._assigned_once = True
        if len(idx) == 0:
            return
        slots = self.formations[self.current].slots_for(len(idx))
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

    def formation_width(self, name: str) -> float:
        """Lateral extent of a formation for the present team, with the robots' size."""
        k = max(1, int(self.present.sum()))
        lat = self.formations[name].slots_for(k)[:, 1]
        return float(lat.max() - lat.min()) + 2 * self.robot_radius + 0.1

    def _needs_corridor_formation(self, t: float) -> bool:
        """True while the target, soon, or any present slot is in a corridor too narrow."""
        if len(self._corridors) == 0 or self.planned == self.corridor_formation:
            return False
        width = self.formation_width(self.planned)
        c = self._corridors
        narrow = np.minimum(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]) < width
        if not narrow.any():
            return False
        c = c[narrow]
        ahead = np.array([(s.x, s.y) for s in (self.path.state(t + d) for d in self.lookahead)])
        refs = self.references(t)[self.present, :2]
        pts = np.concatenate([ahead, refs])
        # A margin of half the planned width around each corridor: switch before the mouth.
        m = width / 2
        inside = (
            (pts[:, None, 0] >= c[None, :, 0] - m) & (pts[:, None, 0] <= c[None, :, 2] + m)
            & (pts[:, None, 1] >= c[None, :, 1] - m) & (pts[:, None, 1] <= c[None, :, 3] + m)
        )
        return bool(inside.any())


def transition_summary(transitions: list[Transition]) -> dict[str, list[float | None]]:
    """Durations by kind, for summary.json (None where the team never settled)."""
    out: dict[str, list[float | None]] = {"switch_time_s": [], "recovery_time_s": []}
    for tr in transitions:
        key = "switch_time_s" if tr.kind == "switch" else "recovery_time_s"
        if tr.kind == "rejoin":
            continue
        out[key].append(None if tr.duration is None else round(tr.duration, 3))
    return out


def finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else x
