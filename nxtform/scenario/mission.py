"""Missions: a path, an arena, a team, a formation and a timeline of events, from YAML.

`formation` is the preferred formation and `formations` (optional) the others the team may
fly, in order of preference (`formations: [wedge, column]`); without it, `formation` then
`corridor_formation`. The supervisor's free-space look-ahead picks the first that fits.

Events: `switch: <formation>` (the operator asks for another shape), `lose: <robot>` and
`restore: <robot>` (in a dry run the robot's brick is switched off and its marker hidden, then
both come back), `add_obstacle: {centre: [x, y], radius_m: r}` (an obstacle appears, in the
world and on nxtform's map). Times are seconds from the mission's start (`at_s`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from nxtform.config import (
    ArenaConfig,
    CircleObstacle,
    ConfigError,
    Section,
    load_arena,
    parse_arena,
    read_yaml,
)
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import PATH_KINDS, ReferencePath, default_path, parse_path

EVENT_KINDS = ("switch", "lose", "restore", "add_obstacle")


@dataclass(frozen=True)
class MissionEvent:
    """One timeline entry: at `at_s`, do `kind` to `target` (formation or robot name)."""

    at_s: float
    kind: str
    target: str = ""
    obstacle: CircleObstacle | None = None


@dataclass(frozen=True)
class Mission:
    name: str
    path: ReferencePath
    arena: ArenaConfig
    robots: int
    formation: str
    duration_s: float
    corridor_formation: str = "column"
    events: tuple[MissionEvent, ...] = field(default_factory=tuple)
    source: str = "<built in>"
    # The formations allowed, in order of preference (`formation` first); () = the default.
    preference: tuple[str, ...] = ()

    def allowed(self) -> tuple[str, ...]:
        """The order of preference the supervisor gets: formation, then the list or default."""
        rest = self.preference or (self.corridor_formation,)
        return tuple(dict.fromkeys((self.formation, *rest)))


def parse_mission(
    top: Section, formations: dict[str, FormationSpec], base_dir: Path
) -> Mission:
    name = top.string("name", Path(top.source).stem)
    robots = top.integer("robots", 4, min=1, max=100)
    formation = top.string("formation", "wedge")
    if formation not in formations:
        raise top.fail("formation", "one of " + ", ".join(formations), formation)
    corridor = top.string("corridor_formation", "column")
    if corridor not in formations:
        raise top.fail("corridor_formation", "one of " + ", ".join(formations), corridor)
    preference = _preference(top, formations)
    raw_arena = top.raw("arena", "configs/arena.yaml")
    if isinstance(raw_arena, str):
        arena_path = Path(raw_arena)
        if not arena_path.is_absolute() and not arena_path.exists():
            arena_path = base_dir / arena_path
        arena = load_arena(arena_path)
    else:
        arena = parse_arena(top.section("arena"))
    raw_path = top.raw("path", "circle")
    if isinstance(raw_path, str):
        if raw_path not in PATH_KINDS:
            raise top.fail("path", "one of " + ", ".join(PATH_KINDS) + " or a path mapping",
                           raw_path)
        path = default_path(raw_path, arena.centre)
    else:
        path = parse_path(top.section("path"))
    duration = top.number("duration_s", 60.0, min=0.0, strict_min=True)
    events = []
    for sec in top.sections("events", []):
        at = sec.number("at_s", min=0.0)
        kinds = [k for k in EVENT_KINDS if sec.has(k)]
        if len(kinds) != 1:
            raise sec.fail(None, "exactly one of " + ", ".join(EVENT_KINDS))
        kind = kinds[0]
        if kind == "switch":
            target = sec.string("switch")
            if target not in formations:
                raise sec.fail("switch", "one of " + ", ".join(formations), target)
            events.append(MissionEvent(at, kind, target))
        elif kind in ("lose", "restore"):
            events.append(MissionEvent(at, kind, sec.string(kind)))
        else:
            ob = sec.section("add_obstacle")
            x, y = ob.vector("centre", 2)
            radius = ob.number("radius_m", min=0.0, strict_min=True)
            ob.done()
            events.append(MissionEvent(at, kind, obstacle=CircleObstacle(x, y, radius)))
        sec.done()
    top.done()
    return Mission(
        name, path, arena, robots, formation, duration, corridor,
        tuple(sorted(events, key=lambda e: e.at_s)), top.source, preference,
    )


def _preference(top: Section, formations: dict[str, FormationSpec]) -> tuple[str, ...]:
    """`formations`: a list of formation names, each one of the formations file's."""
    raw = top.raw("formations", [])
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise top.fail("formations", "a list of formation names", raw)
    for name in raw:
        if name not in formations:
            raise top.fail("formations", "names from " + ", ".join(formations), name)
    return tuple(raw)


def load_mission(path: str | Path, formations: dict[str, FormationSpec]) -> Mission:
    p = Path(path)
    mission = parse_mission(read_yaml(p), formations, p.parent)
    return mission


def check_robot_names(mission: Mission, names: list[str]) -> None:
    """Every robot an event names must be on the team."""
    for e in mission.events:
        if e.kind in ("lose", "restore") and e.target not in names:
            raise ConfigError(
                f"{mission.source}: events: expected a robot of the team ({', '.join(names)}), "
                f"got {e.target!r}"
            )
