"""Free-space look-ahead: which formation, at which spacing, fits the stretch of path ahead.

The supervisor asks, every `period_s`, whether the formation it flies will still fit where the
virtual target is going, and which formation would: the mission's formations in order of
preference, each at its full spacing and then scaled down in steps to a floor, are laid along
the reference path at `samples` instants over the next `horizon_s`, and every slot of every
candidate at every instant is measured against the free space. One numpy pass over
candidates x samples x slots: no Python loop over robots or instants beyond sampling the path.

What "fits" means (docs/control.md, "Free space decides"): a slot's point keeps a robot's radius
plus `margin_m` from

- the arena's bounds and every wall (axis-aligned rectangles);
- a declared corridor's long sides: a corridor is a passage, so its flanks count as walls
  (a wedge's outer slot beside the corridor's mouth is blocked even where no wall is drawn);
- circular obstacles and robots that are lost (not in the formation, standing where last seen)
  only where a robot could not go round them: a post with room for a robot on one side of it,
  across the path, is the avoidance field's job and does not decide the formation.

The intrusion of a slot is how far it is inside that forbidden margin (metres, <= 0: clear); a
candidate fits the stretch when its largest intrusion over all slots and samples is <= 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig, RectObstacle
from nxtform.control.avoidance import ORBIT_MARGIN_M
from nxtform.control.formation import min_slot_distance
from nxtform.control.reference import ReferencePath, WaypointPath
from nxtform.geometry import Array

# Far enough to stand for "to the arena's edge and beyond" for a corridor's flanks.
_FAR = 1e3
# Up to this many points, `_hard_xy` takes the rectangles in one broadcast; beyond, one at a
# time on arrays of the points' shape (the bulk of a look-ahead over every instant).
_FEW_POINTS = 512


@dataclass(frozen=True)
class FreeSpaceParams:
    """The look-ahead's settings; defaults sized for 0.1-0.2 m/s targets and 0.3 m spacing."""

    horizon_s: float = 10.0  # how far ahead "fits" looks (time on the path): a team re-forms
    samples: int = 21  # instants over the horizon, the present included (0.5 s apart)
    # A new candidate, down or back up, is chosen to fit this many horizons where one does:
    # the choice then lasts, instead of shrinking one step each time the stretch moves on.
    lasting: int = 2
    margin_m: float = ORBIT_MARGIN_M  # clearance beyond a robot's radius (the field's)
    scale_floor: float = 0.5  # smallest fraction of a formation's spacing tried
    scale_steps: int = 5  # spacings tried per formation, 1 down to the floor
    # Scaled slots stay two radii plus this apart: beyond the robot field's orbit (two radii
    # + 0.05) with room for tracking error. At the safety filter's own 0.03 two robots on
    # their slots sat at its limit and were held off them (the edge missions' shrunken
    # shapes: 24-37 s held each, never settled).
    pair_clearance_m: float = 0.07
    # The formation flown is kept while it intrudes by no more than this (m): a candidate on
    # the edge of fitting does not flip between fitting and not with each sample.
    keep_m: float = 0.01
    hold_s: float = 1.5  # a more preferred candidate must fit this long before switching up
    # When the flown candidate will not fit and none fits `lasting` horizons, the one taken is
    # the most preferred of those fitting one horizon whose intrusion over the `lasting` ones
    # is within this of the least (m): the spacing that comes closest to lasting, at once,
    # not the least shrink that fits one horizon (near the arena's edge a wide shape went
    # down a step each time the stretch moved on: 13 switches in 60 s).
    closest_tol_m: float = 0.01
    period_s: float = 0.2  # the look-ahead runs at most this often (the stretch moves ~2 cm)
    refuse_after_s: float = 3.0  # a mission with nothing fitting for longer is refused


@dataclass(frozen=True)
class Candidate:
    """One formation at one scale of its spacing, as the look-ahead weighs it."""

    formation: str
    scale: float
    rank: int  # position in the order of preference (formations, then scales descending)


@dataclass(frozen=True)
class Verdict:
    """The look-ahead's answer: per candidate, its largest intrusion ahead and now (m)."""

    candidates: tuple[Candidate, ...]
    worst_m: Array  # (S,) largest intrusion over the stretch (the horizon)
    now_m: Array  # (S,) largest intrusion at the present instant
    lasting_m: Array  # (S,) largest intrusion over the longer stretch (`lasting` horizons)

    @property
    def fits(self) -> Array:
        return self.worst_m <= 0.0

    def first_fit(self) -> Candidate | None:
        """The most preferred candidate that fits the whole stretch, or None."""
        ok = np.nonzero(self.fits)[0]
        return self.candidates[int(ok[0])] if len(ok) else None

    def first_lasting(self) -> Candidate | None:
        """The most preferred candidate that fits the longer stretch too, or None."""
        ok = np.nonzero(self.lasting_m <= 0.0)[0]
        return self.candidates[int(ok[0])] if len(ok) else None

    def closest_lasting(self, tol_m: float) -> Candidate | None:
        """Of the candidates that fit the stretch, the most preferred whose intrusion over the
        longer one is within `tol_m` of the least, or None when none fits the stretch: where
        nothing lasts, the shape that comes closest is taken at once, not a step at a time."""
        ok = np.nonzero(self.fits)[0]
        if len(ok) == 0:
            return None
        near = self.lasting_m[ok] <= float(self.lasting_m[ok].min()) + tol_m
        return self.candidates[int(ok[np.nonzero(near)[0][0]])]


class FreeSpace:
    """The arena's free space for robots of one radius, and the slot test against it."""

    def __init__(self, arena: ArenaConfig, robot_radius: float,
                 params: FreeSpaceParams | None = None) -> None:
        self.params = params or FreeSpaceParams()
        self.radius = robot_radius
        self.q = robot_radius + self.params.margin_m  # clearance a robot's centre needs
        self.bounds = np.array([arena.x_min, arena.y_min, arena.x_max, arena.y_max])
        self.rects = np.vstack([arena.walls_array(), corridor_flanks(arena)])
        self.circles = arena.circles_array()
        # Counts the map's changes (`add_circle`): what was weighed before one is stale.
        self.version = 0

    def hard_intrusion(self, pts: Array) -> Array:
        """Intrusion `(...)` of points `(..., 2)` into the bounds' and rectangles' margins."""
        return self._hard_xy(pts[..., 0], pts[..., 1])

    def _hard_xy(self, x: Array, y: Array) -> Array:
        """`hard_intrusion` of the points with coordinates `x`, `y` (any one shape).

        A rectangle's signed distance is max(dx, dy), the per-axis gaps, except beyond one
        of its corners (both gaps > 0), where it is their hypot: the hypot, the costly call,
        is taken only there. One rectangle at a time, on arrays of the points' shape, and
        the intrusion is the margin less the nearest rectangle's distance: the same values
        as the (points x rectangles) broadcast, in a third of the time (the look-ahead's
        bulk, tests/control/test_small_team_paths.py)."""
        b, q = self.bounds, self.q
        out = np.maximum(np.maximum(b[0] + q - x, x - (b[2] - q)),
                         np.maximum(b[1] + q - y, y - (b[3] - q)))
        if len(self.rects) and np.size(x) <= _FEW_POINTS:
            # Few points (the look-ahead's new instants, the circles' sides): one broadcast
            # over the rectangles, the same values, in a dozen numpy calls instead of a
            # dozen per rectangle.
            signed = self._rect_distances(np.asarray(x), np.asarray(y))
            return np.maximum(out, q - signed.min(axis=-1))
        nearest: Array | None = None
        for x0, y0, x1, y1 in self.rects.tolist():
            dx = np.maximum(x0 - x, x - x1)
            dy = np.maximum(y0 - y, y - y1)
            signed = np.maximum(dx, dy)
            np.hypot(dx, dy, out=signed, where=(dx > 0.0) & (dy > 0.0))
            nearest = signed if nearest is None else np.minimum(nearest, signed, out=nearest)
        if nearest is not None:
            out = np.maximum(out, q - nearest)
        return out

    def _rect_distances(self, x: Array, y: Array) -> Array:
        """Signed distance `(..., K)` from the points `x`, `y` (one shape) to each rectangle:
        max(dx, dy) of the per-axis gaps, their hypot beyond a corner (both gaps > 0)."""
        r = self.rects
        xx, yy = x[..., None], y[..., None]
        dx = np.maximum(r[:, 0] - xx, xx - r[:, 2])
        dy = np.maximum(r[:, 1] - yy, yy - r[:, 3])
        return np.where((dx > 0.0) & (dy > 0.0), np.hypot(dx, dy), np.maximum(dx, dy))

    def in_narrows(self, pts: Array, half_width: float) -> bool:
        """Whether any robot at `pts` `(n, 2)` is closer to a wall or a corridor's flank than
        `half_width` plus a robot's clearance: still in a passage a formation that wide would
        not fit through (switching to it now would send robots into the walls). A robot
        inside a rectangle (distance <= 0) is closer than any positive reach."""
        if len(self.rects) == 0 or len(pts) == 0:
            return False
        reach = self.q + half_width
        return bool(np.any(self._rect_distances(pts[:, 0], pts[:, 1]) < reach))

    def circle_intrusion(self, pts: Array, circles: Array, normals: Array) -> Array:
        """Intrusion `(S, K, n)` of slot points `(S, K, n, 2)` into the margins of circles
        `(C, 3)` that a robot could not pass: for each instant k (path normal `normals[k]`)
        a circle is passable when a robot's centre fits beside it on either side."""
        return self._circle_xy(pts[..., 0], pts[..., 1], circles, normals)

    def _circle_xy(self, x: Array, y: Array, circles: Array, normals: Array) -> Array:
        """`circle_intrusion` of the points with coordinates `x`, `y` `(S, K, n)`; a circle
        that blocks at no instant is skipped, the others measured one at a time."""
        if len(circles) == 0:
            return np.full(x.shape, -math.inf)
        reach = circles[:, 2] + self.q  # (C,)
        side = normals[:, None, :] * reach[None, :, None]  # (K, C, 2)
        centre = circles[None, :, :2]
        beside = np.stack([centre + side, centre - side])  # (2, K, C, 2)
        clear = self.hard_intrusion(beside) <= 0.0
        if len(circles) > 1:  # the side must also be clear of the other circles
            d = np.linalg.norm(beside[..., None, :] - circles[None, None, None, :, :2], axis=-1)
            own = np.eye(len(circles), dtype=bool)[None, None]
            clear &= np.all((d >= circles[:, 2] + self.q) | own, axis=-1)
        blocking = ~clear.any(axis=0)  # (K, C)
        out = np.full(x.shape, -math.inf)
        for c in np.nonzero(blocking.any(axis=0))[0]:
            ddx, ddy = x - circles[c, 0], y - circles[c, 1]
            intr = reach[c] - np.sqrt(ddx * ddx + ddy * ddy)
            np.maximum(out, np.where(blocking[None, :, None, c], intr, -math.inf), out=out)
        return out

    def add_circle(self, x: float, y: float, r: float) -> None:
        """A post put down during the flight: from now part of the free space's map."""
        self.circles = np.vstack([self.circles, [[x, y, r]]])
        self.version += 1

    def weigh(self, targets: Array, offsets: Array, lost: Array | None = None) -> Array:
        """Largest intrusion `(S, K)` of each candidate's slots at each instant.

        `targets` `(K, 3)`: the target's x, y, theta at the instants; `offsets` `(S, n, 2)`:
        each candidate's slots (already scaled); `lost` `(L, 2)`: where lost robots stand."""
        c, s = np.cos(targets[:, 2]), np.sin(targets[:, 2])
        a, lat = offsets[:, None, :, 0], offsets[:, None, :, 1]  # (S, 1, n)
        cc, ss = c[None, :, None], s[None, :, None]
        px = targets[None, :, None, 0] + cc * a - ss * lat  # (S, K, n)
        py = targets[None, :, None, 1] + ss * a + cc * lat
        intr = self._hard_xy(px, py)
        circles = self.circles
        if lost is not None and len(lost):
            circles = np.vstack([circles, np.column_stack([lost, np.full(len(lost),
                                                                         self.radius)])])
        if len(circles):
            normals = np.column_stack([-s, c])
            intr = np.maximum(intr, self._circle_xy(px, py, circles, normals))
        return intr.max(axis=-1)


def corridor_flanks(arena: ArenaConfig) -> Array:
    """A declared corridor's two long sides as rectangles `(2C, 4)` reaching far outwards:
    a slot beside the passage, level with it, is as blocked as one in a wall."""
    out = []
    for c in arena.corridors:
        if runs_along_x(c, arena):  # flanks below and above
            out += [(c.x_min, -_FAR, c.x_max, c.y_min), (c.x_min, c.y_max, c.x_max, _FAR)]
        else:
            out += [(-_FAR, c.y_min, c.x_min, c.y_max), (c.x_max, c.y_min, _FAR, c.y_max)]
    return np.array(out, dtype=float).reshape(-1, 4)


def runs_along_x(c: RectObstacle, arena: ArenaConfig, eps: float = 0.01) -> bool:
    """Whether a corridor is travelled along x: the sides walls touch are its flanks (a
    passage through a wall is often shorter than it is wide); with no wall, its longer side."""
    def near(a: float, b: float) -> bool:
        return abs(a - b) < eps

    below_above = any(
        (near(w.y_max, c.y_min) or near(w.y_min, c.y_max))
        and w.x_min < c.x_max and w.x_max > c.x_min for w in arena.walls)
    left_right = any(
        (near(w.x_max, c.x_min) or near(w.x_min, c.x_max))
        and w.y_min < c.y_max and w.y_max > c.y_min for w in arena.walls)
    if below_above != left_right:
        return below_above
    return c.x_max - c.x_min >= c.y_max - c.y_min


def scales_for(slots: Array, robot_radius: float, params: FreeSpaceParams) -> Array:
    """The spacings tried for one formation, 1 down to its floor: the floor is the larger of
    `scale_floor` and the scale at which two slots would be closer than two radii plus the
    pair clearance (a formation is never shrunk into its own robots)."""
    closest = min_slot_distance(slots)
    floor = params.scale_floor
    if math.isfinite(closest) and closest > 0:
        floor = max(floor, (2 * robot_radius + params.pair_clearance_m) / closest)
    if floor >= 1.0:
        return np.ones(1)
    return np.linspace(1.0, floor, params.scale_steps)


def target_samples(path: ReferencePath, times: Array) -> Array:
    """The target's x, y, theta `(K, 3)` at the given times (a waypoint path's `poses`,
    without a `TargetState` for each)."""
    ts = np.asarray(times, dtype=float).tolist()
    if isinstance(path, WaypointPath):
        return np.array(path.poses(ts)).reshape(-1, 3)
    states = [path.state(t) for t in ts]
    return np.array([(s.x, s.y, s.theta) for s in states]).reshape(-1, 3)


def arc_lengths(targets: Array) -> Array:
    """Distance travelled by the target `(K,)` from the first sample, along the samples."""
    step = np.hypot(np.diff(targets[:, 0]), np.diff(targets[:, 1]))
    return np.concatenate([[0.0], np.cumsum(step)])
