"""Wiring mistakes built into the simulated robots (`python -m hw_mock --wiring ...`), for the
first-flight check (`nxtform calibrate motors --check`) to find.

The fleet file says how each robot is built; a mistake makes the world's robot differ from it,
in the world only, where the hardware would differ:

- `swapped`: the left motor's cable is in the right port and the other way round;
- `left-reversed`, `right-reversed`, `both-reversed`: a motor mounted turned around (its wheel
  runs backwards for a positive power; its encoder still counts up);
- `unplugged-left`, `unplugged-right`: no motor on that port (the brick drives nothing);
- `off`: the brick is switched off from the start (no device, no answer);
- `marker-rot-<deg>`: the marker is mounted turned by that many degrees counter-clockwise
  (the camera draws it so; the robot drives as before).

Text form: `r2=swapped,r3=left-reversed,r4=marker-rot-90,r1=unplugged-left,r5=off`; several
mistakes of one robot joined by `+` (`r6=swapped+marker-rot-180`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

from hw_mock.world import RobotBody

MISTAKES = ("swapped", "left-reversed", "right-reversed", "both-reversed", "unplugged-left",
            "unplugged-right", "off", "marker-rot-<deg>")
_ROT = re.compile(r"^marker-rot-(-?\d+(?:\.\d+)?)$")


@dataclass(frozen=True)
class RobotWiring:
    """The mistakes of one robot (all False / 0: built as the fleet file says)."""

    swapped: bool = False
    reversed_left: bool = False
    reversed_right: bool = False
    unplugged_left: bool = False
    unplugged_right: bool = False
    off: bool = False
    marker_yaw_deg: float = 0.0

    def body(self, b: RobotBody) -> RobotBody:
        """The robot as built: ports swapped, motors turned around, ports left empty."""
        left, right = (b.right_port, b.left_port) if self.swapped else (b.left_port, b.right_port)
        # `unplugged-left`: the port the left wheel's motor should be on has nothing on it.
        empty = tuple(p for p, dead in ((b.left_port, self.unplugged_left),
                                        (b.right_port, self.unplugged_right)) if dead)
        return dataclasses.replace(
            b, left_port=left, right_port=right, unplugged=empty,
            mounting=(-1 if self.reversed_left else 1, -1 if self.reversed_right else 1))

    @property
    def marker_yaw_rad(self) -> float:
        return math.radians(self.marker_yaw_deg)


def parse_wiring(text: str, names: list[str]) -> dict[str, RobotWiring]:
    """`r2=swapped,r3=left-reversed+marker-rot-90` -> per robot name; ValueError naming the
    part that is wrong and what was expected."""
    out: dict[str, RobotWiring] = {}
    for part in (x.strip() for x in text.split(",")):
        if not part:
            continue
        name, eq, what = part.partition("=")
        if not eq or not what:
            raise ValueError(f"{part!r}: expected <robot>=<mistake>[+<mistake>...]")
        if name not in names:
            raise ValueError(f"{part!r}: no robot {name!r} in the world (it has "
                             f"{', '.join(names)})")
        if name in out:
            raise ValueError(f"{part!r}: robot {name} is given twice (join its mistakes with +)")
        w = RobotWiring()
        for m in what.split("+"):
            w = _add(w, m.strip(), part)
        out[name] = w
    return out


def _add(w: RobotWiring, m: str, part: str) -> RobotWiring:
    flags = {"swapped": {"swapped": True}, "left-reversed": {"reversed_left": True},
             "right-reversed": {"reversed_right": True},
             "both-reversed": {"reversed_left": True, "reversed_right": True},
             "unplugged-left": {"unplugged_left": True},
             "unplugged-right": {"unplugged_right": True}, "off": {"off": True}}
    if m in flags:
        return dataclasses.replace(w, **flags[m])
    rot = _ROT.match(m)
    if rot is not None:
        return dataclasses.replace(w, marker_yaw_deg=float(rot.group(1)))
    raise ValueError(f"{part!r}: unknown mistake {m!r} (expected one of {', '.join(MISTAKES)})")
