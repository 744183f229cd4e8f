"""Mission events acted out by the world process (the `event` request of its control socket).

PROTOCOL (one JSON object per connection, as every control request; see hw_mock.process):

    {"cmd": "event", "kind": "lose", "robot": "r2"}
        The robot's brick is switched off (motors unpowered, its pty gone, its state lost) and
        its marker covered by an occluder in every frame from now on.
        -> {"kind": "lose", "robot": "r2", "index": 1, "was_off": false, "off": true,
            "hidden": true, "t_world": ...}
    {"cmd": "event", "kind": "restore", "robot": "r2"}
        The brick is switched on again if it was off (counters zero, outputs idle, a new pty at
        the same path) and its marker uncovered.
        -> {"kind": "restore", "robot": "r2", "index": 1, "was_off": true, "off": false,
            "hidden": false, "t_world": ...}
    {"cmd": "event", "kind": "add_obstacle", "x": 2.0, "y": 1.5, "radius_m": 0.1}
        A circular obstacle (metres, world frame) is added to the world's obstacles (the walls
        stay); the world counts contacts with it. The camera does not draw it.
        -> {"kind": "add_obstacle", "obstacle": [x, y, r], "obstacles": <count>, "t_world": ...}

A bad request raises ValueError naming the field and what was expected; the control socket
replies `{"error": "ValueError: ..."}`, which `world_request` raises as RuntimeError.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from hw_mock.brick import MockBrickFarm
from hw_mock.world import World

WORLD_EVENT_KINDS = ("lose", "restore", "add_obstacle")


class EventTarget(Protocol):
    """What an event acts on: a WorldProcess, or anything with its world, bricks and markers."""

    world: World
    farm: MockBrickFarm
    hidden: np.ndarray  # (N,) bool, True: marker covered; world.bodies order


def apply_world_event(wp: EventTarget, req: dict[str, Any]) -> dict[str, Any]:
    """Act out one `event` request on the world; reply what was done (see PROTOCOL)."""
    kind = req.get("kind")
    if kind in ("lose", "restore"):
        return _lose_or_restore(wp, str(kind), req)
    if kind == "add_obstacle":
        return _add_obstacle(wp, req)
    raise ValueError(f"event: kind: expected one of {', '.join(WORLD_EVENT_KINDS)}, got {kind!r}")


def _lose_or_restore(wp: EventTarget, kind: str, req: dict[str, Any]) -> dict[str, Any]:
    """Switch a robot's brick off and cover its marker, or switch it on and uncover it."""
    names = [b.name for b in wp.world.bodies]
    name = req.get("robot")
    if not isinstance(name, str) or name not in names:
        raise ValueError(f"event {kind}: robot: expected one of {', '.join(names)}, got {name!r}")
    i = names.index(name)
    server = wp.farm.server(name)
    was_off = bool(server.off)
    if kind == "lose":
        server.switch_off()
        wp.hidden[i] = True
    else:
        if was_off:  # a brick that is on keeps its state and its link
            server.switch_on()
        wp.hidden[i] = False
    return {"kind": kind, "robot": name, "index": i, "was_off": was_off, "off": bool(server.off),
            "hidden": bool(wp.hidden[i]), "t_world": wp.world.t}


def _add_obstacle(wp: EventTarget, req: dict[str, Any]) -> dict[str, Any]:
    """Append a circle to the world's obstacles, keeping the walls."""
    x, y = _number(req, "x"), _number(req, "y")
    r = _number(req, "radius_m")
    if r <= 0.0:
        raise ValueError(f"event add_obstacle: radius_m: expected a number > 0, got {r!r}")
    w = wp.world
    with w.lock:
        w.set_obstacles(np.vstack([w.obstacles, [x, y, r]]), w.walls)
        count = len(w.obstacles)
    return {"kind": "add_obstacle", "obstacle": [x, y, r], "obstacles": count, "t_world": w.t}


def _number(req: dict[str, Any], key: str) -> float:
    """A finite JSON number (not a bool, not a string) from the request."""
    v = req.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"event add_obstacle: {key}: expected a finite number, got {v!r}")
    return float(v)
