"""The files the product and its simulated world exchange, and nothing else between them.

- `scenario.json`, written by nxtform and given to the world process on its command line
  (`python -m hw_mock --scenario FILE`): the robots flown, the arena, where a person puts the
  robots and the world's seed. The world builds itself from it and needs no formation, path or
  mission of the product's.
- `world.json`, written by the world once it runs: where its devices are (brick ptys, the
  frame ring, the control socket) and its clock's start (integer ns).

Both sides read and write these through this module; it imports only the config leaf, so the
world can use it without knowing the controller.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from nxtform.config import (
    ArenaConfig,
    BrickAddress,
    CircleObstacle,
    FleetConfig,
    RectObstacle,
    ReferenceMarker,
    RobotConfig,
)
from nxtform.errors import ConfigError

SCENARIO_FILE = "scenario.json"
WORLD_FILE = "world.json"
# The world process's clock start (seconds) when none is given on its command line (tests of
# long uptimes; `python -m hw_mock --clock-start-s`).
ENV_CLOCK_START = "NXTFORM_WORLD_CLOCK_START_S"
SCENARIO_VERSION = 1


@dataclass(frozen=True)
class WorldScenario:
    """What the world process needs of a scenario."""

    name: str
    fleet: FleetConfig
    arena: ArenaConfig
    start_poses: np.ndarray  # (N, 3) x, y, theta of each robot of `fleet`, in order
    seed: int


def write_scenario(path: Path, s: WorldScenario) -> Path:
    """Write `s` to `path` (atomically: a world never reads half a file); returns the path."""
    doc = {
        "version": SCENARIO_VERSION, "name": s.name, "seed": int(s.seed),
        "fleet": {"source": s.fleet.source, "robots": [asdict(r) for r in s.fleet.robots]},
        "arena": asdict(s.arena),
        "start_poses": np.asarray(s.start_poses, dtype=float).tolist(),
    }
    _write_json(path, doc)
    return path


def read_scenario(path: Path) -> WorldScenario:
    """The scenario file written by `write_scenario`; ConfigError naming the file otherwise."""
    doc = _read_json(path, "a scenario file")
    try:
        if doc["version"] != SCENARIO_VERSION:
            raise ValueError(f"version {doc['version']!r}, expected {SCENARIO_VERSION}")
        robots = tuple(_robot(r) for r in doc["fleet"]["robots"])
        fleet = FleetConfig(robots, str(doc["fleet"]["source"]))
        arena = _arena(doc["arena"])
        starts = np.asarray(doc["start_poses"], dtype=float).reshape(-1, 3)
        if len(starts) != len(robots):
            raise ValueError(f"{len(starts)} start poses for {len(robots)} robots")
        return WorldScenario(str(doc["name"]), fleet, arena, starts, int(doc["seed"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: expected a scenario file (version {SCENARIO_VERSION}): "
                          f"{type(exc).__name__}: {exc}") from None


def _robot(d: dict[str, Any]) -> RobotConfig:
    brick = BrickAddress(str(d["brick"]["kind"]), str(d["brick"]["address"]))
    return RobotConfig(**{**_only(RobotConfig, d), "brick": brick})


def _arena(d: dict[str, Any]) -> ArenaConfig:
    return ArenaConfig(**{
        **_only(ArenaConfig, d),
        "obstacles": tuple(CircleObstacle(**o) for o in d["obstacles"]),
        "walls": tuple(RectObstacle(**w) for w in d["walls"]),
        "reference_markers": tuple(ReferenceMarker(**m) for m in d["reference_markers"]),
        "corridors": tuple(RectObstacle(**c) for c in d["corridors"]),
    })


def _only(cls: type, d: dict[str, Any]) -> dict[str, Any]:
    """The fields of dataclass `cls` from `d`: each one required, none other allowed."""
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)} for {cls.__name__}")
    return {k: d[k] for k in names}


@dataclass(frozen=True)
class WorldInfo:
    """What a controller needs to reach a running world (the contents of world.json)."""

    pid: int
    shm: str
    bricks: dict[str, str]  # mock brick name (fleet `mock:<name>`) -> pty path
    control: str  # control socket path
    names: list[str]
    fps: float
    image_size: tuple[int, int]
    t_start_ns: int  # the world clock's start (its frame grid's t0)
    # Host hands a command to its link -> the brick applies it, with the lease (4 telegrams).
    command_latency_s: float

    @staticmethod
    def load(path: str | Path) -> WorldInfo:
        """Read world.json (or `<dir>/world.json`)."""
        p = Path(path)
        if p.is_dir():
            p = p / WORLD_FILE
        d = _read_json(p, "a world.json")
        try:
            d["image_size"] = tuple(d["image_size"])
            return WorldInfo(**d)
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"{p}: expected a world.json: {exc}") from None

    def write(self, path: Path) -> None:
        _write_json(path, asdict(self))


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found (expected {what})") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: expected {what}: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected {what}: the top level is not an object")
    return doc
