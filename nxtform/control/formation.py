"""Formations: shapes as slot lists, and each slot's reference as it moves with the target.

A slot is an offset (along, lateral) in the virtual target's frame: along is forward, lateral
is to the left. The formation moves as a rigid body with the target, so on a curve every slot
turns about the same centre of rotation with the same w_t: a slot's reference runs on a
concentric circle and the formation keeps its width and shape on curves. On a straight line
the slots run on parallel lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nxtform.config import ConfigError, Section, read_yaml
from nxtform.control.reference import TargetState
from nxtform.geometry import Array

KINDS = ("column", "row", "wedge", "diamond", "echelon", "custom")
MIN_ROBOTS, MAX_ROBOTS = 1, 100


@dataclass(frozen=True)
class FormationSpec:
    """A named formation: a generator kind with its spacing, or an explicit slot list."""

    name: str
    kind: str
    spacing_m: float = 0.3
    side: str = "right"  # echelon only: which way the line trails
    slots: tuple[tuple[float, float], ...] = ()

    def slots_for(self, n: int) -> Array:
        """Slot offsets `(n, 2)` (along, lateral) for a team of n robots."""
        if not MIN_ROBOTS <= n <= MAX_ROBOTS:
            raise ConfigError(f"formation {self.name}: expected 1 to {MAX_ROBOTS} robots, got {n}")
        s = self.spacing_m
        k = np.arange(n, dtype=float)
        if self.kind == "column":
            return np.stack([-k * s, np.zeros(n)], axis=1)
        if self.kind == "row":
            return np.stack([np.zeros(n), ((n - 1) / 2 - k) * s], axis=1)
        if self.kind == "wedge":
            rank = np.ceil(k / 2)
            side = np.where(k % 2 == 1, 1.0, -1.0)
            return np.stack([-rank * s, side * rank * s], axis=1)
        if self.kind == "echelon":
            sign = -1.0 if self.side == "right" else 1.0
            return np.stack([-k * s, sign * k * s], axis=1)
        if self.kind == "diamond":
            return _diamond(n, s)
        if n > len(self.slots):
            raise ConfigError(
                f"formation {self.name}: has {len(self.slots)} slots, expected at least {n}"
            )
        return np.asarray(self.slots[:n], dtype=float)


def _diamond(n: int, s: float) -> Array:
    """Rows of width 1, 2, .., m, .., 2, 1 on a triangular lattice of pitch s, front to back."""
    m = 1
    while m * m < n:
        m += 1
    widths = list(range(1, m + 1)) + list(range(m - 1, 0, -1))
    out: list[tuple[float, float]] = []
    for row, width in enumerate(widths):
        for j in range(width):
            out.append((-row * s * math.sqrt(3) / 2, ((width - 1) / 2 - j) * s))
    return np.asarray(out[:n], dtype=float)


def slot_states(target: TargetState, slots: Array) -> Array:
    """Each slot's reference `(N, 5)` = x, y, theta, v, w, moving rigidly with the target.

    The slot point's velocity in the target frame is (v - w l, w a) for offset (a, l); its
    heading is that velocity's direction, and its turn rate adds the rate of change of that
    direction (zero while v_t and w_t are constant, so w_i = w_t on a circle: that term's
    numpy calls are made only for a target whose v or w changes). Called a few times a tick,
    so written in few numpy calls: at a handful of robots each call's fixed cost is the cost.
    """
    negative_zero = target.w == 0.0 and math.copysign(1.0, target.w) < 0.0
    rate = target.dv != 0.0 or target.dw != 0.0 or negative_zero
    if len(slots) <= SMALL_TEAM:
        return _small_slot_states(target, slots, rate)
    a = slots[:, 0]
    lat = slots[:, 1]
    c, s = math.cos(target.theta), math.sin(target.theta)
    out = np.empty((len(slots), 5))
    x, y, th, u, w = out.T  # views of the columns, written in place
    np.multiply(a, c, out=x)
    x += target.x
    x -= s * lat
    np.multiply(a, s, out=y)
    y += target.y
    y += c * lat
    np.multiply(lat, -target.w, out=u)
    u += target.v  # v - w l
    q = target.w * a
    speed2 = u * u
    speed2 += q * q
    moving = speed2 > 1e-12
    psi = np.arctan2(q, u)
    if not moving.all():
        psi[~moving] = 0.0
    if rate:
        du = target.dv - target.dw * lat
        dq = target.dw * a
        dpsi = np.where(moving, (dq * u - q * du) / np.where(moving, speed2, 1.0), 0.0)
        np.add(dpsi, target.w, out=w)
    else:  # w_t + a zero dpsi is w_t (a w_t of -0.0 could keep its sign: done above)
        w.fill(target.w)
    psi += target.theta
    psi += np.pi
    np.mod(psi, 2 * np.pi, out=th)
    th -= np.pi
    np.sqrt(speed2, out=u)
    return out


# Up to this many slots `slot_states` runs `_small_slot_states` (Python floats, one numpy
# call): 5 against 12 us at 4 slots on CPU time, 10 against 12 at 10, the two even at 13.
SMALL_TEAM = 10


def _small_slot_states(target: TargetState, slots: Array, rate: bool) -> Array:
    """`slot_states` for a handful of slots: each step on Python floats in the numpy path's
    order of operations, the arctan2 (whose numpy results are not libm's) by numpy for all
    slots at once, so the states are the numpy path's bit for bit
    (tests/control/test_small_team_paths.py). `rate`: the heading's rate term is needed."""
    c, s = math.cos(target.theta), math.sin(target.theta)
    tx, ty, tv, tw, dv, dw = target.x, target.y, target.v, target.w, target.dv, target.dw
    pts = slots.tolist()
    us = [lat * -tw + tv for _, lat in pts]
    qs = [tw * a for a, _ in pts]
    psis = np.arctan2(qs, us).tolist()
    rows = []
    for (a, lat), u, q, psi in zip(pts, us, qs, psis, strict=True):
        speed2 = u * u + q * q
        moving = speed2 > 1e-12
        w = tw
        if rate:
            dpsi = (dw * a * u - q * (dv - dw * lat)) / speed2 if moving else 0.0
            w = dpsi + tw
        th = ((psi if moving else 0.0) + target.theta + math.pi) % _TWO_PI - math.pi
        rows.append((tx + c * a - s * lat, ty + s * a + c * lat, th, math.sqrt(speed2), w))
    return np.array(rows, dtype=float).reshape(-1, 5)


_TWO_PI = 2 * math.pi


def min_slot_distance(slots: Array) -> float:
    """Smallest distance between two slots (inf for one slot)."""
    if len(slots) < 2:
        return math.inf
    d = np.linalg.norm(slots[:, None, :] - slots[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(slots), 1)].min())


def parse_formations(top: Section) -> dict[str, FormationSpec]:
    out: dict[str, FormationSpec] = {}
    entries = top.section("formations")
    top.done()
    for name, _ in entries.items():
        sec = entries.section(name)
        kind = sec.string("kind", choices=KINDS)
        slots: tuple[tuple[float, float], ...] = ()
        if kind == "custom":
            raw = sec.raw("slots")
            ok = isinstance(raw, list) and raw and all(
                isinstance(p, (list, tuple)) and len(p) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
                for p in raw
            )
            if not ok:
                raise sec.fail("slots", "a list of [along, lateral] pairs in metres", raw)
            slots = tuple((float(p[0]), float(p[1])) for p in raw)
        spec = FormationSpec(
            name=name,
            kind=kind,
            spacing_m=sec.number("spacing_m", 0.3, min=0.0, max=10.0, strict_min=True),
            side=sec.string("side", "right", choices=("left", "right")),
            slots=slots,
        )
        sec.done()
        out[name] = spec
    return out


def load_formations(path: str | Path) -> dict[str, FormationSpec]:
    return parse_formations(read_yaml(path))
