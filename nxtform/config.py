"""YAML -> validated, typed objects; every error names the file, the key and what was expected.

Each config file has one loader (`load_fleet`, `load_arena`, `load_formations`, ...). They share
`Section`, a reader over one mapping that knows where it came from, so that a message such as
``configs/fleet.yaml: robots[2].track_m: expected a number > 0, got 'wide'`` can be given for
any key without each loader formatting its own.
"""

from __future__ import annotations

import math
import re
import reprlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

from nxtform.errors import ConfigError

T = TypeVar("T")


_MISSING = object()

# A wrong value as an error shows it: whole when short, else its first entries (a mission's
# `formations:` given the formations file's whole mapping stays one readable line).
_SHOWN = reprlib.Repr()  # (keyword arguments only from Python 3.12)
_SHOWN.maxlevel, _SHOWN.maxdict, _SHOWN.maxstring, _SHOWN.maxother = 2, 4, 60, 60
_SHOWN.maxlist = _SHOWN.maxtuple = _SHOWN.maxset = 6


def shown(value: Any) -> str:
    """`repr(value)`, cut to its first entries and characters when long."""
    return _SHOWN.repr(value)


@dataclass
class Section:
    """Typed reads from one YAML mapping, with the file and key path kept for error messages."""

    data: dict[str, Any]
    source: str
    prefix: str = ""
    _read: set[str] = field(default_factory=set)

    def where(self, key: str | None = None) -> str:
        path = self.prefix if key is None else (f"{self.prefix}.{key}" if self.prefix else key)
        return f"{self.source}: {path or '<top level>'}"

    def fail(self, key: str | None, expected: str, got: Any = _MISSING) -> ConfigError:
        tail = "" if got is _MISSING else f", got {shown(got)}"
        return ConfigError(f"{self.where(key)}: expected {expected}{tail}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self._read.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise self.fail(key, "this key (it is required)")
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        min: float | None = None,
        max: float | None = None,
        strict_min: bool = False,
    ) -> float:
        value = self.raw(key, default)
        expected = "a number"
        if min is not None:
            expected += f" {'>' if strict_min else '>='} {min:g}"
        if max is not None:
            expected += f" and <= {max:g}" if min is not None else f" <= {max:g}"
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not number or not math.isfinite(value):
            raise self.fail(key, expected, value)
        if min is not None and (value <= min if strict_min else value < min):
            raise self.fail(key, expected, value)
        if max is not None and value > max:
            raise self.fail(key, expected, value)
        return float(value)

    def integer(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        min: int | None = None,
        max: int | None = None,
    ) -> int:
        value = self.raw(key, default)
        rng = ""
        if min is not None and max is not None:
            rng = f" from {min} to {max}"
        elif min is not None:
            rng = f" >= {min}"
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"a whole number{rng}", value)
        if (min is not None and value < min) or (max is not None and value > max):
            raise self.fail(key, f"a whole number{rng}", value)
        return value

    def string(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] = ()) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value:
            raise self.fail(key, "a non-empty string", value)
        if choices and value not in choices:
            raise self.fail(key, "one of " + ", ".join(choices), value)
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, "true or false", value)
        return value

    def vector(self, key: str, length: int, default: Any = _MISSING) -> tuple[float, ...]:
        value = self.raw(key, default)
        if (
            not isinstance(value, (list, tuple))
            or len(value) != length
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        ):
            raise self.fail(key, f"a list of {length} numbers", value)
        return tuple(float(v) for v in value)

    def section(self, key: str, default: Any = _MISSING) -> Section:
        value = self.raw(key, default)
        if not isinstance(value, dict):
            raise self.fail(key, "a mapping", value)
        return Section(value, self.source, f"{self.prefix}.{key}" if self.prefix else key)

    def sections(self, key: str, default: Any = _MISSING, *, min_items: int = 0) -> list[Section]:
        """A list of mappings, each as a Section named `key[i]`."""
        value = self.raw(key, default)
        if not isinstance(value, list) or len(value) < min_items:
            raise self.fail(key, f"a list of at least {min_items} mappings", value)
        out = []
        for i, item in enumerate(value):
            name = f"{self.prefix}.{key}[{i}]" if self.prefix else f"{key}[{i}]"
            if not isinstance(item, dict):
                raise ConfigError(f"{self.source}: {name}: expected a mapping, got {shown(item)}")
            out.append(Section(item, self.source, name))
        return out

    def items(self) -> Iterator[tuple[str, Any]]:
        for key in self.data:
            self._read.add(key)
            yield key, self.data[key]

    def done_reading_all(self) -> None:
        """Mark every key as read: for mappings whose keys are names, not a schema."""
        self._read.update(self.data)

    def done(self) -> None:
        """Reject keys that nothing read: a typo must not be silently ignored."""
        unknown = [k for k in self.data if k not in self._read]
        if unknown:
            known = ", ".join(sorted(self._read)) or "none"
            raise ConfigError(
                f"{self.where(str(unknown[0]))}: unknown key (known keys here: {known})"
            )


def read_yaml(path: str | Path) -> Section:
    """Read a YAML file whose top level is a mapping."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except UnicodeDecodeError as exc:  # a binary file, or text in another encoding
        raise ConfigError(f"{p}: not a text file: expected YAML in UTF-8, byte {exc.start} is "
                          f"0x{exc.object[exc.start]:02x}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a folder, expected a YAML file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{at}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: <top level>: expected a mapping, got {type(data).__name__}")
    return Section(data, str(p))


def unique(sections: list[Section], key: str, values: list[T]) -> None:
    """Raise naming the second entry that repeats a value of `key`."""
    seen: dict[Any, int] = {}
    for i, (sec, v) in enumerate(zip(sections, values, strict=True)):
        if v in seen:
            raise ConfigError(
                f"{sec.where(key)}: expected a value not used by another entry, got {v!r} "
                f"(already used by entry {seen[v]})"
            )
        seen[v] = i


# ---------------------------------------------------------------------------------------- fleet

MOTOR_PORTS = ("A", "B", "C")
_BT_ADDRESS = re.compile(r"^([0-9A-Fa-f]{2}:){5}[0-9A-Fa-f]{2}$")


@dataclass(frozen=True)
class BrickAddress:
    """How to reach one brick: `kind` is bluetooth, devfile, usb or mock; `address` as given."""

    kind: str
    address: str

    @staticmethod
    def parse(text: str) -> BrickAddress | None:
        """`00:16:53:..` -> bluetooth, `/dev/...` or a path -> devfile, `usb[:name]`, `mock:<n>`."""
        if _BT_ADDRESS.match(text):
            return BrickAddress("bluetooth", text.upper())
        if text == "usb" or text.startswith("usb:"):
            return BrickAddress("usb", text[4:])
        if text.startswith("mock:") and text[5:]:
            return BrickAddress("mock", text[5:])
        if text.startswith("/") or text.startswith("./"):
            return BrickAddress("devfile", text)
        return None


@dataclass(frozen=True)
class MarkerConfig:
    """What the camera needs of one robot: its name and its marker (id, side, height)."""

    name: str
    marker_id: int
    marker_size_m: float
    marker_height_m: float
    # How far the marker is mounted turned from the robot's heading (deg, counter-clockwise):
    # the tracker turns the marker's heading back by it. `calibrate motors --check` measures it.
    marker_yaw_deg: float = field(default=0.0, kw_only=True)


@dataclass(frozen=True)
class RobotConfig(MarkerConfig):
    """One robot of the fleet: its marker, its brick and its drive base."""

    brick: BrickAddress
    left_port: str
    right_port: str
    motor_direction: int
    wheel_radius_m: float
    track_m: float
    radius_m: float


@dataclass(frozen=True)
class MarkerFleet:
    """The robots as the camera knows them (`load_markers`): enough to track, not to drive."""

    robots: tuple[MarkerConfig, ...]
    source: str = "<built in>"

    def by_name(self, name: str) -> MarkerConfig:
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(name)

    def names(self) -> list[str]:
        return [r.name for r in self.robots]


@dataclass(frozen=True)
class FleetConfig(MarkerFleet):
    """The whole fleet (`load_fleet`): markers, bricks and drive bases."""

    robots: tuple[RobotConfig, ...]
    source: str = "<built in>"

    def by_name(self, name: str) -> RobotConfig:
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(name)


# The keys of a fleet entry beyond the marker's: read by the commands that drive.
DRIVE_KEYS = ("brick", "left_port", "right_port", "motor_direction", "wheel_radius_m",
              "track_m", "radius_m")


def _marker(sec: Section) -> MarkerConfig:
    return MarkerConfig(
        name=sec.string("name"),
        marker_id=sec.integer("marker_id", min=0, max=999),
        marker_size_m=sec.number("marker_size_m", min=0.0, max=1.0, strict_min=True),
        marker_height_m=sec.number("marker_height_m", min=0.0, max=2.0),
        marker_yaw_deg=sec.number("marker_yaw_deg", 0.0, min=-180.0, max=180.0),
    )


def _robot(sec: Section) -> RobotConfig:
    sec.string("name")  # first, then the brick: the keys a robot is known by
    brick_text = sec.string("brick")
    brick = BrickAddress.parse(brick_text)
    if brick is None:
        raise sec.fail(
            "brick",
            "a Bluetooth address (00:16:53:AA:BB:CC), a device file (/dev/rfcomm0), "
            "'usb' or 'usb:<name>', or 'mock:<name>'",
            brick_text,
        )
    left = sec.string("left_port", "B", choices=MOTOR_PORTS)
    right = sec.string("right_port", "C", choices=MOTOR_PORTS)
    if left == right:
        raise sec.fail("right_port", f"a port other than left_port ({left})", right)
    direction = sec.integer("motor_direction", 1)
    if direction not in (1, -1):
        raise sec.fail("motor_direction", "1 or -1", direction)
    m = _marker(sec)
    return RobotConfig(
        m.name, m.marker_id, m.marker_size_m, m.marker_height_m,
        marker_yaw_deg=m.marker_yaw_deg,
        brick=brick,
        left_port=left,
        right_port=right,
        motor_direction=direction,
        wheel_radius_m=sec.number("wheel_radius_m", min=0.0, max=0.5, strict_min=True),
        track_m=sec.number("track_m", min=0.0, max=2.0, strict_min=True),
        radius_m=sec.number("radius_m", 0.09, min=0.0, max=2.0, strict_min=True),
    )


def parse_fleet(top: Section) -> FleetConfig:
    """Every robot with its marker, brick and drive base (`fly`, `bricks`, `calibrate
    motors`): a missing brick key is an error naming it."""
    entries = top.sections("robots", min_items=1)
    top.done()
    robots = []
    for sec in entries:
        robots.append(_robot(sec))
        sec.done()
    unique(entries, "name", [r.name for r in robots])
    unique(entries, "marker_id", [r.marker_id for r in robots])
    unique(entries, "brick", [r.brick for r in robots])
    return FleetConfig(tuple(robots), top.source)


def parse_markers(top: Section) -> MarkerFleet:
    """Every robot's name and marker only (`track`, `markers`): a fleet file of marker keys
    is enough, a full one is read too. The drive keys are not checked here (the commands that
    drive check them), but any other key is still an error: a typo must not pass."""
    entries = top.sections("robots", min_items=1)
    top.done()
    robots = []
    for sec in entries:
        robots.append(_marker(sec))
        for key in DRIVE_KEYS:
            sec.raw(key, None)
        sec.done()
    unique(entries, "name", [r.name for r in robots])
    unique(entries, "marker_id", [r.marker_id for r in robots])
    return MarkerFleet(tuple(robots), top.source)


def load_markers(path: str | Path) -> MarkerFleet:
    """The fleet file as the tracking commands need it (`parse_markers`)."""
    return parse_markers(read_yaml(path))


def load_fleet(path: str | Path) -> FleetConfig:
    """The fleet file with everything driving needs (`parse_fleet`)."""
    return parse_fleet(read_yaml(path))


def mock_fleet(
    count: int,
    *,
    wheel_radius_m: float = 0.028,
    track_m: float = 0.12,
    marker_size_m: float = 0.08,
    marker_height_m: float = 0.12,
    radius_m: float = 0.09,
) -> FleetConfig:
    """A fleet of `count` identical TriBot-like robots on mock bricks, for dry runs and tests."""
    robots = tuple(
        RobotConfig(
            name=f"r{i + 1}",
            marker_id=i + 1,
            marker_size_m=marker_size_m,
            marker_height_m=marker_height_m,
            brick=BrickAddress("mock", f"r{i + 1}"),
            left_port="B",
            right_port="C",
            motor_direction=1,
            wheel_radius_m=wheel_radius_m,
            track_m=track_m,
            radius_m=radius_m,
        )
        for i in range(count)
    )
    return FleetConfig(robots, "<mock fleet>")


# ---------------------------------------------------------------------------------------- arena


@dataclass(frozen=True)
class CircleObstacle:
    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class RectObstacle:
    """An axis-aligned wall or block: corridors are made of two of them."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float


@dataclass(frozen=True)
class ReferenceMarker:
    """A marker fixed flat on the floor at a surveyed position (centre), for the camera's pose."""

    marker_id: int
    x: float
    y: float
    size_m: float
    yaw: float = 0.0


@dataclass(frozen=True)
class ArenaConfig:
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    obstacles: tuple[CircleObstacle, ...] = ()
    walls: tuple[RectObstacle, ...] = ()
    reference_markers: tuple[ReferenceMarker, ...] = ()
    source: str = "<built in>"
    # Passages narrower than a formation may be: regions (rectangles) where the supervisor
    # switches to a narrow formation; their width is the rectangle's shorter side.
    corridors: tuple[RectObstacle, ...] = ()

    def circles_array(self) -> Any:
        """Circular obstacles as an `(M, 3)` array x, y, radius."""
        import numpy as np

        return np.array([(o.x, o.y, o.radius) for o in self.obstacles]).reshape(-1, 3)

    def walls_array(self) -> Any:
        """Walls as an `(K, 4)` array x_min, y_min, x_max, y_max."""
        import numpy as np

        return np.array([(w.x_min, w.y_min, w.x_max, w.y_max) for w in self.walls]).reshape(-1, 4)

    def walls_and_edges_array(self) -> Any:
        """The walls and the arena's four edges as walls 1 m thick, `(K + 4, 4)`: what keeps a
        robot on the floor (and in the camera's view) for avoidance and the deadlock rule."""
        import numpy as np

        x0, y0, x1, y1 = self.x_min, self.y_min, self.x_max, self.y_max
        edges = [(x0 - 1, y0 - 1, x1 + 1, y0), (x0 - 1, y1, x1 + 1, y1 + 1),
                 (x0 - 1, y0, x0, y1), (x1, y0, x1 + 1, y1)]
        return np.vstack([self.walls_array(), np.array(edges)])

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2)

    @property
    def size(self) -> tuple[float, float]:
        return (self.x_max - self.x_min, self.y_max - self.y_min)


def parse_arena(top: Section) -> ArenaConfig:
    bounds = top.section("bounds")
    x_min, y_min = bounds.vector("min", 2)
    x_max, y_max = bounds.vector("max", 2)
    bounds.done()
    if x_max <= x_min or y_max <= y_min:
        raise bounds.fail("max", f"both coordinates greater than min ({x_min:g}, {y_min:g})")
    obstacles = []
    for sec in top.sections("obstacles", []):
        x, y = sec.vector("centre", 2)
        obstacles.append(CircleObstacle(x, y, sec.number("radius_m", min=0.0, strict_min=True)))
        sec.done()
    walls = [_rect(sec) for sec in top.sections("walls", [])]
    corridors = [_rect(sec) for sec in top.sections("corridors", [])]
    markers = []
    marker_secs = top.sections("reference_markers", [])
    for sec in marker_secs:
        x, y = sec.vector("centre", 2)
        markers.append(
            ReferenceMarker(
                marker_id=sec.integer("marker_id", min=0, max=999),
                x=x,
                y=y,
                size_m=sec.number("size_m", min=0.0, strict_min=True),
                yaw=math.radians(sec.number("yaw_deg", 0.0)),
            )
        )
        sec.done()
    unique(marker_secs, "marker_id", [m.marker_id for m in markers])
    top.done()
    return ArenaConfig(
        x_min, y_min, x_max, y_max, tuple(obstacles), tuple(walls), tuple(markers), top.source,
        tuple(corridors),
    )


def _rect(sec: Section) -> RectObstacle:
    (ax, ay), (bx, by) = sec.vector("min", 2), sec.vector("max", 2)
    if bx <= ax or by <= ay:
        raise sec.fail("max", f"both coordinates greater than min ({ax:g}, {ay:g})")
    sec.done()
    return RectObstacle(ax, ay, bx, by)


def load_arena(path: str | Path) -> ArenaConfig:
    return parse_arena(read_yaml(path))
