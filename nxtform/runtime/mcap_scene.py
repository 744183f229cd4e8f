"""What run.mcap draws of the floor in Foxglove's 3D panel: the arena, the path, the obstacles.

Foxglove's well-known `SceneUpdate` (no plugin needed): the arena's bounds as a line loop, its
walls as flat blocks, its posts as cylinders, its corridors as translucent floor patches, the
virtual target's path over the run as a line, each in the floor frame and kept for the whole
file (no lifetime). Obstacles a mission puts down later get a scene update of their own at
their time. Only message building here: the writing is `nxtform.runtime.mcap_log`'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Vector3,
)

from nxtform.config import ArenaConfig, CircleObstacle, RectObstacle
from nxtform.control.reference import ReferencePath
from nxtform.scenario.mission import MissionEvent

FRAME = "floor"
# Heights drawn (the floor is z = 0): walls and posts stand this tall, corridors lie flat.
WALL_H_M = 0.10
CORRIDOR_H_M = 0.002
# The path is drawn from the target's state every this many seconds of mission time.
PATH_STEP_S = 0.05

WALL = Color(r=0.45, g=0.45, b=0.50, a=1.0)
POST = Color(r=0.85, g=0.35, b=0.20, a=1.0)
CORRIDOR = Color(r=0.30, g=0.60, b=0.90, a=0.25)
BOUNDS = Color(r=0.9, g=0.9, b=0.9, a=1.0)
PATH = Color(r=0.20, g=0.80, b=0.30, a=1.0)


def _at(x: float, y: float, z: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(w=1.0))


def _block(r: RectObstacle, height: float, color: Color) -> CubePrimitive:
    return CubePrimitive(
        pose=_at((r.x_min + r.x_max) / 2, (r.y_min + r.y_max) / 2, height / 2),
        size=Vector3(x=r.x_max - r.x_min, y=r.y_max - r.y_min, z=height), color=color)


def _post(o: CircleObstacle) -> CylinderPrimitive:
    return CylinderPrimitive(pose=_at(o.x, o.y, WALL_H_M / 2),
                             size=Vector3(x=2 * o.radius, y=2 * o.radius, z=WALL_H_M),
                             bottom_scale=1.0, top_scale=1.0, color=POST)


def _line(xy: np.ndarray, kind: LinePrimitiveLineType, color: Color) -> LinePrimitive:
    return LinePrimitive(type=kind, pose=_at(0.0, 0.0, 0.0), thickness=2.0, scale_invariant=True,
                         points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in xy],
                         color=color)


def path_points(path: ReferencePath, duration_s: float) -> np.ndarray:
    """The virtual target's positions (K, 2) over the run, every PATH_STEP_S."""
    ts = np.linspace(0.0, duration_s, max(2, int(np.ceil(duration_s / PATH_STEP_S)) + 1))
    return np.array([(s.x, s.y) for s in map(path.state, ts)])


def arena_scene(arena: ArenaConfig, path_xy: np.ndarray) -> SceneUpdate:
    """The floor as it is at the start: bounds, walls, posts, corridors, and the path."""
    corners = np.array([(arena.x_min, arena.y_min), (arena.x_max, arena.y_min),
                        (arena.x_max, arena.y_max), (arena.x_min, arena.y_max)])
    entities = [
        SceneEntity(frame_id=FRAME, id="arena",
                    lines=[_line(corners, LinePrimitiveLineType.LineLoop, BOUNDS)],
                    cubes=[_block(w, WALL_H_M, WALL) for w in arena.walls],
                    cylinders=[_post(o) for o in arena.obstacles]),
        SceneEntity(frame_id=FRAME, id="corridors",
                    cubes=[_block(c, CORRIDOR_H_M, CORRIDOR) for c in arena.corridors]),
        SceneEntity(frame_id=FRAME, id="path",
                    lines=[_line(path_xy, LinePrimitiveLineType.LineStrip, PATH)]),
    ]
    return SceneUpdate(entities=entities)


def obstacle_scenes(events: Sequence[MissionEvent]) -> list[tuple[float, SceneUpdate]]:
    """(mission time, update) for each obstacle the mission puts down, one entity each."""
    out = []
    for k, ev in enumerate(events):
        if ev.kind == "add_obstacle" and ev.obstacle is not None:
            out.append((ev.at_s, SceneUpdate(entities=[SceneEntity(
                frame_id=FRAME, id=f"obstacle-{k}", cylinders=[_post(ev.obstacle)])])))
    return out
