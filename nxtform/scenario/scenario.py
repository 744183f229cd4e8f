"""`Scenario`: one mission, resolved, as every part of a run (and the world process) takes it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig, FleetConfig
from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import ReferencePath
from nxtform.scenario.mission import MissionEvent
from nxtform.scenario.placement import place_near_slots
from nxtform.scenario.wire import WorldScenario


@dataclass(frozen=True)
class Scenario:
    """What is flown: the team, where, along what, in which formations, with what events."""

    name: str
    fleet: FleetConfig
    arena: ArenaConfig
    path: ReferencePath
    formations: dict[str, FormationSpec]
    formation: str
    corridor_formation: str
    duration_s: float
    events: tuple[MissionEvent, ...]
    seed: int
    source: str = "<command line>"
    # The formations allowed, in order of preference (the supervisor's look-ahead picks).
    preference: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        return self.fleet.names()

    @property
    def n(self) -> int:
        return len(self.fleet.robots)

    @property
    def radius(self) -> np.ndarray:
        """Each robot's radius (m), in fleet order."""
        return np.array([r.radius_m for r in self.fleet.robots])

    def slots(self, formation: str | None = None) -> np.ndarray:
        """The slot offsets of `formation` (default the starting one) for this team."""
        return self.formations[formation or self.formation].slots_for(self.n)

    def start_poses(self) -> np.ndarray:
        """Where a person puts the robots for a dry run (drawn from the seed)."""
        refs0 = slot_states(self.path.state(0.0), self.slots())
        return place_near_slots(refs0, self.arena, float(self.radius.max()), self.seed)

    def world_events(self) -> tuple[MissionEvent, ...]:
        """The events the world acts out (lose, restore, add_obstacle); switch is nxtform's."""
        return tuple(ev for ev in self.events if ev.kind != "switch")

    def for_world(self) -> WorldScenario:
        """What the world process is given (scenario.json)."""
        return WorldScenario(self.name, self.fleet, self.arena, self.start_poses(), self.seed)
