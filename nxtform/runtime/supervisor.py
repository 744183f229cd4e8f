"""The supervisor: turns the mission (path, formation, roster) into slot references each tick."""

from __future__ import annotations

import numpy as np

from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import ReferencePath, TargetState
from nxtform.geometry import Array


class Supervisor:
    """Fixed path and formation; robot i holds slot i (the behaviours issue adds the rest)."""

    def __init__(self, path: ReferencePath, formation: FormationSpec, n: int) -> None:
        self.path = path
        self.formation = formation
        self.slots = formation.slots_for(n)
        self.active = np.ones(n, dtype=bool)

    def target(self, t: float) -> TargetState:
        return self.path.state(t)

    def references(self, t: float) -> Array:
        """Slot references `(N, 5)` at mission time t."""
        return slot_states(self.path.state(t), self.slots)
