"""From a command's options to one `Scenario`: the mission file or the options, the team, checks.

Every run resolves what it flies here, once: the in-process dry run, the whole loop (which hands
the world process its part as scenario.json), `nxtform world` and the random missions.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nxtform.config import ArenaConfig, FleetConfig, load_arena, load_fleet, mock_fleet
from nxtform.control.formation import load_formations, min_slot_distance, slot_states
from nxtform.control.reference import PATH_KINDS, ReferencePath, default_path, load_path
from nxtform.errors import ConfigError, UsageError
from nxtform.scenario.flyable import check_flyable
from nxtform.scenario.mission import Mission, check_robot_names, load_mission
from nxtform.scenario.scenario import Scenario


@dataclass(frozen=True)
class ScenarioOptions:
    """What a command says about what to fly (`nxtform fly`'s options of the same names)."""

    formation: str = "wedge"
    robots: int = 4
    path: str = "circle"
    duration_s: float = 60.0
    seed: int = 1
    fleet: Path = Path("configs/fleet.yaml")
    arena: Path = Path("configs/arena.yaml")
    formations: Path = Path("configs/formations.yaml")
    mission: Path | None = None
    dry_run: bool = True


def resolve(o: ScenarioOptions) -> Scenario:
    """The scenario the options name; UsageError or ConfigError (one line each) if it cannot
    be flown as given."""
    formations = load_formations(o.formations)
    if o.formation not in formations:
        raise UsageError(f"--formation: expected one of {', '.join(formations)} (from "
                         f"{o.formations}), got {o.formation!r}")
    mission = load_mission(o.mission, formations) if o.mission is not None else _cli_mission(o)
    fleet = dry_fleet(o.fleet, mission.robots) if o.dry_run else load_fleet(o.fleet)
    check_robot_names(mission, fleet.names())
    s = Scenario(mission.name, fleet, mission.arena, mission.path, formations,
                 mission.formation, mission.corridor_formation, mission.duration_s,
                 mission.events, o.seed, mission.source, mission.allowed())
    clearance = 2 * float(s.radius.max())
    if s.n > 1 and min_slot_distance(s.slots()) < clearance:
        raise ConfigError(
            f"formation {s.formation}: slots {min_slot_distance(s.slots()):.2f} m apart, "
            f"expected at least {clearance:.2f} m (two robot radii from {fleet.source})")
    check_flyable(s)
    return s


def _cli_mission(o: ScenarioOptions) -> Mission:
    """A one-line mission made of the command's options."""
    arena = load_arena(o.arena)
    return Mission("cli", path_option(o.path, arena.centre), arena, o.robots, o.formation,
                   o.duration_s)


def path_option(text: str, centre: tuple[float, float]) -> ReferencePath:
    """`--path`: a built-in path around the arena's centre, or a path YAML file."""
    if text in PATH_KINDS:
        return default_path(text, centre)
    if Path(text).suffix in (".yaml", ".yml") or Path(text).exists():
        return load_path(text)
    raise UsageError(f"--path: expected one of {', '.join(PATH_KINDS)} or a YAML file, got "
                     f"{text!r}")


def dry_fleet(path: Path, robots: int) -> FleetConfig:
    """The first N robots of the fleet file when it has enough, else N mock robots like them."""
    if path.exists():
        fleet = load_fleet(path)
        if len(fleet.robots) >= robots:
            return FleetConfig(fleet.robots[:robots], fleet.source)
        r0 = fleet.robots[0]
        return mock_fleet(
            robots, wheel_radius_m=r0.wheel_radius_m, track_m=r0.track_m,
            marker_size_m=r0.marker_size_m, marker_height_m=r0.marker_height_m,
            radius_m=r0.radius_m,
        )
    return mock_fleet(robots)


def warn_if_infeasible(s: Scenario, v_max: float | None) -> None:
    """Say so when a slot must go faster than the robots can (`v_max`), or runs off the arena
    (closer to its edge than a robot's radius): there the formation cannot hold."""
    slots, arena = s.slots(), s.arena
    radius_m = float(s.radius.max())
    fastest, worst_out = 0.0, 0.0
    for t in np.linspace(0.0, s.duration_s, 200):
        refs = slot_states(s.path.state(t), slots)
        fastest = max(fastest, float(refs[:, 3].max()))
        worst_out = max(worst_out, float(_past_edge(refs, arena, radius_m).max()))
    v = v_max or math.inf
    if fastest > 0.9 * v:
        print(f"nxtform fly: warning: formation {s.formation} on this path needs slot speeds up "
              f"to {fastest:.2f} m/s, the robots are limited to {v:.2f} m/s: expect it to "
              "stretch", file=sys.stderr)
    if worst_out > 0.0:  # flyable (check_flyable): some allowed shape or spacing fits there
        print(f"nxtform fly: note: formation {s.formation} at full spacing on this path puts "
              f"slots up to {worst_out * 100:.0f} cm past the arena's edge (less a robot's "
              f"radius, {arena.source}): there the supervisor flies it smaller, or another of "
              f"{', '.join(s.preference or (s.formation,))}, where one fits", file=sys.stderr)


def _past_edge(refs: np.ndarray, arena: ArenaConfig, radius_m: float) -> np.ndarray:
    """How far each slot is past the arena's edge less a robot's radius (negative: inside)."""
    return np.maximum.reduce([arena.x_min + radius_m - refs[:, 0],
                              refs[:, 0] - (arena.x_max - radius_m),
                              arena.y_min + radius_m - refs[:, 1],
                              refs[:, 1] - (arena.y_max - radius_m)])
