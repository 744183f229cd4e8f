"""Virtual-target reference paths: where the formation's target is, and how it moves, at time t.

Every path gives a `TargetState` (x, y, theta, v, w and their rates dv, dw) at any time, so
the formation can move its slots rigidly with the target and the tracking law can feed the
target's motion forward. Paths: a straight line, a circle, a figure-eight (Gerono lemniscate)
and a waypoint path made of straight segments joined by arcs, optionally looped.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from nxtform.config import ConfigError, Section, read_yaml
from nxtform.geometry import wrap_angle


@dataclass(frozen=True)
class TargetState:
    """The virtual target at one instant; v in m/s along theta, w in rad/s counter-clockwise."""

    x: float
    y: float
    theta: float
    v: float
    w: float
    dv: float = 0.0
    dw: float = 0.0


class ReferencePath(Protocol):
    """Anything that says where the virtual target is at time t (seconds from the start)."""

    def state(self, t: float) -> TargetState: ...


@dataclass(frozen=True)
class LinePath:
    """Straight line from `start` along `heading` at constant `speed`."""

    start: tuple[float, float]
    heading: float
    speed: float

    def state(self, t: float) -> TargetState:
        s = self.speed * t
        return TargetState(
            self.start[0] + s * math.cos(self.heading),
            self.start[1] + s * math.sin(self.heading),
            self.heading,
            self.speed,
            0.0,
        )


@dataclass(frozen=True)
class CirclePath:
    """Circle about `centre`, counter-clockwise when `ccw`, starting at angle `phase` (rad)."""

    centre: tuple[float, float]
    radius: float
    speed: float
    ccw: bool = True
    phase: float = -math.pi / 2

    def state(self, t: float) -> TargetState:
        sign = 1.0 if self.ccw else -1.0
        w = sign * self.speed / self.radius
        a = self.phase + w * t
        theta = a + sign * math.pi / 2
        return TargetState(
            self.centre[0] + self.radius * math.cos(a),
            self.centre[1] + self.radius * math.sin(a),
            wrap_angle(theta),
            self.speed,
            w,
        )


@dataclass(frozen=True)
class Figure8Path:
    """Gerono lemniscate x = a sin(u), y = b sin(2u), u = 2 pi t / period: speed and turn vary."""

    centre: tuple[float, float]
    half_width: float
    half_height: float
    period: float

    @staticmethod
    def with_speed(
        centre: tuple[float, float], half_width: float, half_height: float, speed: float
    ) -> Figure8Path:
        """The figure-eight whose mean speed is `speed` (period = perimeter / speed)."""
        u = np.linspace(0.0, 2 * math.pi, 2001)
        dx = half_width * np.cos(u)
        dy = 2 * half_height * np.cos(2 * u)
        perimeter = float(np.trapezoid(np.hypot(dx, dy), u))
        return Figure8Path(centre, half_width, half_height, perimeter / speed)

    def _derivs(self, t: float) -> tuple[float, ...]:
        om = 2 * math.pi / self.period
        u = om * t
        a, b = self.half_width, self.half_height
        x = a * math.sin(u)
        y = b * math.sin(2 * u)
        dx = a * om * math.cos(u)
        dy = 2 * b * om * math.cos(2 * u)
        ddx = -a * om**2 * math.sin(u)
        ddy = -4 * b * om**2 * math.sin(2 * u)
        dddx = -a * om**3 * math.cos(u)
        dddy = -8 * b * om**3 * math.cos(2 * u)
        return x, y, dx, dy, ddx, ddy, dddx, dddy

    def state(self, t: float) -> TargetState:
        x, y, dx, dy, ddx, ddy, dddx, dddy = self._derivs(t)
        v2 = dx * dx + dy * dy
        v = math.sqrt(v2)
        cross = dx * ddy - dy * ddx
        w = cross / v2
        dv = (dx * ddx + dy * ddy) / v
        dcross = dx * dddy - dy * dddx
        dw = dcross / v2 - 2 * cross * (dx * ddx + dy * ddy) / (v2 * v2)
        return TargetState(
            self.centre[0] + x, self.centre[1] + y, math.atan2(dy, dx), v, w, dv, dw
        )


@dataclass(frozen=True)
class _Segment:
    """A piece of constant curvature: starts at (x, y, theta), runs `length` metres."""

    x: float
    y: float
    theta: float
    length: float
    curvature: float


class WaypointPath:
    """Straight legs between waypoints, each corner rounded by an arc, at constant speed.

    After the last waypoint the target stops there (v = 0), or starts again when `loop`.
    """

    def __init__(
        self,
        points: list[tuple[float, float]],
        speed: float,
        corner_radius: float = 0.3,
        loop: bool = False,
    ) -> None:
        if len(points) < 2:
            raise ValueError("a waypoint path needs at least two points")
        if speed <= 0 or corner_radius <= 0:
            raise ValueError("speed and corner radius must be positive")
        pts = [np.asarray(p, dtype=float) for p in points]
        if loop and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        self.speed = speed
        self.loop = loop
        self.segments = self._build(pts, corner_radius, loop)
        self.length = sum(s.length for s in self.segments)
        # Where each segment starts along the path, as Python floats: `state` finds its
        # segment with `bisect`, a tenth of np.searchsorted's fixed cost (the path is sampled
        # one instant at a time, a few times a tick and 41 more for each look-ahead).
        self._starts: list[float] = np.cumsum([0.0] + [s.length for s in self.segments]).tolist()
        # Each segment's numbers as Python floats, with its heading's cosine and sine and the
        # heading wrapped (what `state` computed on every call: the same values, made once).
        self._pieces: list[tuple[float, ...]] = [
            (float(g.x), float(g.y), float(g.theta), float(g.curvature), math.cos(g.theta),
             math.sin(g.theta), wrap_angle(g.theta)) for g in self.segments]

    @staticmethod
    def _build(pts: list[np.ndarray], r: float, loop: bool) -> list[_Segment]:
        n = len(pts)
        corners = range(n) if loop else range(1, n - 1)
        # For each corner: the tangent points where the arc starts and ends.
        arc_in: dict[int, np.ndarray] = {}
        arc_out: dict[int, np.ndarray] = {}
        turns: dict[int, float] = {}
        for i in corners:
            a, b, c = pts[(i - 1) % n], pts[i], pts[(i + 1) % n]
            d1, d2 = b - a, c - b
            l1, l2 = float(np.linalg.norm(d1)), float(np.linalg.norm(d2))
            if l1 < 1e-9 or l2 < 1e-9:
                raise ValueError(f"waypoints {i - 1}..{i + 1} repeat a point")
            h1, h2 = math.atan2(d1[1], d1[0]), math.atan2(d2[1], d2[0])
            turn = wrap_angle(h2 - h1)
            cut = r * math.tan(abs(turn) / 2)
            if cut > min(l1, l2) / 2 + 1e-9:
                raise ValueError(
                    f"corner radius {r} m is too large for the turn at waypoint {i}"
                )
            arc_in[i] = b - d1 / l1 * cut
            arc_out[i] = b + d2 / l2 * cut
            turns[i] = turn
        segments: list[_Segment] = []
        legs = range(n) if loop else range(n - 1)
        for i in legs:
            j = (i + 1) % n
            start = arc_out.get(i, pts[i])
            end = arc_in.get(j, pts[j])
            d = end - start
            heading = math.atan2(pts[j][1] - pts[i][1], pts[j][0] - pts[i][0])
            length = float(np.linalg.norm(d))
            if length > 1e-9:
                segments.append(_Segment(start[0], start[1], heading, length, 0.0))
            if j in turns and abs(turns[j]) > 1e-9:
                k = math.copysign(1.0 / r, turns[j])
                segments.append(_Segment(end[0], end[1], heading, abs(turns[j]) * r, k))
        return segments

    def state(self, t: float) -> TargetState:
        x, y, th, k, moving = self._at(t)
        v = self.speed if moving else 0.0
        return TargetState(x, y, th, v, k * v)

    def poses(self, times: list[float]) -> list[tuple[float, float, float]]:
        """The target's (x, y, theta) at each of `times`, as `state` gives them (the
        look-ahead samples some 40 instants a call, and needs no more)."""
        return [self._at(t)[:3] for t in times]

    def _at(self, t: float) -> tuple[float, float, float, float, bool]:
        """(x, y, theta wrapped, curvature) as Python floats and whether the target moves,
        at time t."""
        s = self.speed * max(float(t), 0.0)
        moving = True
        if self.loop:
            s = s % self.length
        elif s >= self.length:
            s, moving = self.length, False
        i = bisect.bisect_right(self._starts, s) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        x0, y0, theta, k, c, sn, wrapped = self._pieces[i]
        u = s - self._starts[i]
        if abs(k) < 1e-12:
            return x0 + u * c, y0 + u * sn, wrapped, k, moving
        th = theta + k * u
        x = x0 + (math.sin(th) - sn) / k
        y = y0 - (math.cos(th) - c) / k
        return x, y, wrap_angle(th), k, moving


PATH_KINDS = ("circle", "line", "figure8")


def default_path(kind: str, centre: tuple[float, float], speed: float = 0.12) -> ReferencePath:
    """The built-in paths about the arena centre, sized for the default 4 m x 3 m arena."""
    cx, cy = centre
    if kind == "circle":
        return CirclePath((cx, cy), 0.9, speed)
    if kind == "line":
        return LinePath((cx - 1.4, cy), 0.0, speed)
    if kind == "figure8":
        return Figure8Path.with_speed((cx, cy), 1.3, 0.6, speed)
    kinds = ", ".join(PATH_KINDS)
    raise ConfigError(f"--path: expected one of {kinds} or a YAML file, got {kind!r}")


def parse_path(sec: Section) -> ReferencePath:
    """A path from YAML: `kind: circle|line|figure8|waypoints` and its numbers."""
    kind = sec.string("kind", choices=("circle", "line", "figure8", "waypoints"))
    speed = sec.number("speed_mps", 0.12, min=0.0, max=2.0, strict_min=True)
    path: ReferencePath
    if kind == "circle":
        path = CirclePath(
            sec.vector("centre", 2),  # type: ignore[arg-type]
            sec.number("radius_m", min=0.0, strict_min=True),
            speed,
            ccw=sec.boolean("ccw", True),
            phase=math.radians(sec.number("phase_deg", -90.0)),
        )
    elif kind == "line":
        path = LinePath(
            sec.vector("start", 2),  # type: ignore[arg-type]
            math.radians(sec.number("heading_deg", 0.0)),
            speed,
        )
    elif kind == "figure8":
        hw = sec.number("half_width_m", min=0.0, strict_min=True)
        path = Figure8Path(
            sec.vector("centre", 2),  # type: ignore[arg-type]
            hw,
            sec.number("half_height_m", min=0.0, strict_min=True),
            sec.number("period_s", 0.0, min=0.0),
        )
        if path.period == 0.0:
            path = Figure8Path.with_speed(path.centre, path.half_width, path.half_height, speed)
    else:
        raw = sec.raw("points")
        if not isinstance(raw, list) or len(raw) < 2 or not all(
            isinstance(p, (list, tuple)) and len(p) == 2
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
            for p in raw
        ):
            raise sec.fail("points", "a list of at least two [x, y] points", raw)
        radius = sec.number("corner_radius_m", 0.3, min=0.0, strict_min=True)
        try:
            path = WaypointPath(
                [(float(p[0]), float(p[1])) for p in raw], speed, radius,
                loop=sec.boolean("loop", False),
            )
        except ValueError as exc:
            raise sec.fail("points", f"a drivable path ({exc})") from None
    sec.done()
    return path


def load_path(path: str | Path) -> ReferencePath:
    """A path file: its top level is the path mapping itself (see `parse_path`)."""
    return parse_path(read_yaml(path))
