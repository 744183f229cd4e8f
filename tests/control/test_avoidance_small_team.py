"""The avoidance layer's quiet-tick gates for small teams (`ObstacleField._field_quiet`,
`NeighbourField._neighbours_quiet`, `SafetyFilter._safety_quiet`) change no result by a bit:
each call, over ticks, gives what the general numpy path gives (SMALL_TEAM 0), on seeded random
scenes with the edge cases mixed in (robots exactly at a gate's distance, coincident robots, no
obstacles, robots touching or inside obstacles, one robot, standing or reversing robots, lost
or unseen robots), and the gates do take the shortcut on some of them. Beyond SMALL_TEAM the
general path alone runs."""

import math

import numpy as np
import pytest
from bitwise import same

import nxtform.control.avoidance as avoidance
from nxtform.control.avoidance import NeighbourField, ObstacleField, SafetyFilter

CIRCLES = np.array([[1.2, 0.1, 0.12], [1.3, 0.35, 0.1], [0.6, 0.8, 0.15]])
RECTS = np.array([[0.0, -1.6, 3.0, -1.5], [0.0, 1.5, 3.0, 1.6], [2.0, -0.3, 2.4, 0.3]])


def general(monkeypatch, fn, *args, **kwargs):
    """`fn` with the gates off (SMALL_TEAM 0): the general numpy path."""
    with pytest.MonkeyPatch.context() as off:  # its own: `monkeypatch` keeps the counters
        off.setattr(avoidance, "SMALL_TEAM", 0)
        return fn(*args, **kwargs)


def count_gate(monkeypatch, cls, name: str) -> list[int]:
    """Wrap a gate to count its calls and its "quiet" answers: [calls, quiet]."""
    seen = [0, 0]
    inner = getattr(cls, name)

    def call(self, *args, **kwargs):
        quiet = inner(self, *args, **kwargs)
        seen[0] += 1
        seen[1] += bool(quiet)
        return quiet

    monkeypatch.setattr(cls, name, call)
    return seen


def obstacle_set(rng: np.random.Generator) -> tuple[np.ndarray | None, np.ndarray | None]:
    """None, empty, the usual circles and walls, or a subset of them."""
    kind = int(rng.integers(0, 5))
    if kind == 0:
        return None, None
    if kind == 1:
        return np.zeros((0, 3)), np.zeros((0, 4))
    if kind == 2:
        return CIRCLES, RECTS
    if kind == 3:
        return CIRCLES[:1], None
    return None, RECTS[1:]


def scene(rng: np.random.Generator, n: int, circles, rects, r: float = 0.09) -> np.ndarray:
    """Poses near the obstacles with the edge cases mixed in: a robot exactly at the field's
    influence distance from an obstacle or another robot, on an obstacle's surface (touching
    its orbit or its filter distance), inside a box, coincident with another robot."""
    poses = np.column_stack([rng.uniform(-0.5, 2.8, n), rng.uniform(-1.4, 1.4, n),
                             rng.uniform(-math.pi, math.pi, n)])
    if rng.uniform() < 0.4:  # spread out: most ticks quiet
        poses[:, :2] = rng.uniform(-3.0, 3.0, (1, 2)) + 0.6 * np.arange(n)[:, None] * [1, 0.3]
    obs = avoidance.Obstacles(circles, rects)
    for i in range(n):
        kind = int(rng.integers(0, 9))
        if kind == 0 and obs.n:  # at a distance from an obstacle's surface
            j = int(rng.integers(0, obs.n))
            gap = float(rng.choice([0.0, 0.03, r + 0.03, r + 0.05, r + 0.05 + 0.35,
                                    r + 0.05 + 0.35 + 1e-12, 1e-7]))
            a = rng.uniform(-math.pi, math.pi)
            lo, hi, rad = obs.lo[0, j], obs.hi[0, j], obs.rad[0, j]
            corner = np.where(rng.uniform(size=2) < 0.5, lo, hi)
            edge = rng.integers(0, 3)
            base = (corner if edge == 0 else np.array([rng.uniform(lo[0], hi[0]), corner[1]])
                    if edge == 1 else np.array([corner[0], rng.uniform(lo[1], hi[1])]))
            out = (np.array([math.cos(a), math.sin(a)]) if edge == 0 or rad > 0
                   else np.sign(base - (lo + hi) / 2.0) * [edge == 2, edge == 1])
            poses[i, :2] = base + (rad + gap) * out
        elif kind == 1 and obs.n:  # inside a box or at a circle's centre
            j = int(rng.integers(0, obs.n))
            poses[i, :2] = obs.lo[0, j] + rng.uniform() * (obs.hi[0, j] - obs.lo[0, j])
        elif kind == 2 and i > 0:  # at a distance from another robot, centre to centre
            j = int(rng.integers(0, i))
            gap = float(rng.choice([0.0, 2 * r + 0.03, 2 * r + 0.05, 2 * r + 0.05 + 0.3,
                                    2 * r + 0.1, 1e-9, 0.25]))
            a = float(rng.choice([0.0, math.pi / 2, rng.uniform(-math.pi, math.pi)]))
            poses[i, :2] = poses[j, :2] + gap * np.array([math.cos(a), math.sin(a)])
            if rng.uniform() < 0.3:
                poses[i, 2] = poses[j, 2]  # the same heading: flying abreast or following
    return poses


def speeds(rng: np.random.Generator, n: int) -> np.ndarray:
    """Forward speeds: standing (+0 and -0), slow, usual, reversing."""
    return rng.choice([0.0, -0.0, 1e-7, 0.05, 0.12, 0.3, -0.1], n) * rng.uniform(0.5, 1.5, n)


def test_obstacle_field_gate_gives_the_general_result(monkeypatch):
    rng = np.random.default_rng(11)
    gate = count_gate(monkeypatch, ObstacleField, "_field_quiet")
    for _ in range(200):
        n = int(rng.integers(1, avoidance.SMALL_TEAM + 1))
        circles, rects = obstacle_set(rng)
        radius = np.full(n, 0.09)
        fast, slow = ObstacleField(circles, rects, radius), ObstacleField(circles, rects, radius)
        poses = scene(rng, n, circles, rects)
        for step in range(8):
            theta_d = poses[:, 2] + rng.choice([0.0, 0.3, math.pi, -math.pi / 2], n)
            kind = step % 3
            reach = (None if kind == 0 else np.where(rng.uniform(size=n) < 0.5, np.inf,
                                                     rng.uniform(0.0, 0.6, n)))
            if kind == 2 and n > 1:
                reach[0] = 0.0
            if step == 5:
                fast.flip(np.ones(n, bool), hold=2)
                slow.flip(np.ones(n, bool), hold=2)
            got = fast.blend(poses, theta_d, reach=reach)
            want = general(monkeypatch, slow.blend, poses, theta_d, reach=reach)
            for a, b in zip(got, want, strict=True):
                assert same(a, b)
            for name in ("side", "cluster_side", "_hold"):
                assert same(getattr(fast, name), getattr(slow, name)), name
            poses = poses + rng.normal(0.0, [0.05, 0.05, 0.2], (n, 3))
    assert gate[1] > 100 and gate[0] - gate[1] > 100, gate  # both answers taken often


def test_neighbour_field_gate_gives_the_general_result(monkeypatch):
    rng = np.random.default_rng(12)
    gate = count_gate(monkeypatch, NeighbourField, "_neighbours_quiet")
    for _ in range(300):
        n = int(rng.integers(1, avoidance.SMALL_TEAM + 1))
        radius = np.full(n, 0.09)
        fast, slow = NeighbourField(radius), NeighbourField(radius)
        poses = scene(rng, n, CIRCLES, RECTS)
        for _step in range(6):
            theta = poses[:, 2] + rng.choice([0.0, 0.2, math.pi], n)
            weight = rng.choice([0.0, 0.5, 1.0], n)
            speed = speeds(rng, n)
            if rng.uniform() < 0.3:  # everyone at one speed and heading: vrel exactly 0
                speed[:] = speed[0]
                poses[:, 2] = theta = np.full(n, theta[0])
            active = rng.uniform(size=n) < 0.85
            p = poses.copy()
            if rng.uniform() < 0.1:
                p[int(rng.integers(0, n))] = np.nan  # not seen
            got = fast.blend(p, theta, weight, speed, active)
            want = general(monkeypatch, slow.blend, p, theta, weight, speed, active)
            for a, b in zip(got, want, strict=True):
                assert same(a, b)
            assert same(fast.side, slow.side)
            poses = poses + rng.normal(0.0, [0.04, 0.04, 0.2], (n, 3))
    assert gate[1] > 300 and gate[0] - gate[1] > 100, gate


def test_safety_filter_gate_gives_the_general_result(monkeypatch):
    rng = np.random.default_rng(13)
    gate = count_gate(monkeypatch, SafetyFilter, "_safety_quiet")
    for _ in range(300):
        n = int(rng.integers(1, avoidance.SMALL_TEAM + 1))
        radius = np.full(n, 0.09)
        fast, slow = SafetyFilter(radius), SafetyFilter(radius)
        circles, rects = obstacle_set(rng)
        poses = scene(rng, n, circles, rects)
        for step in range(6):
            v = speeds(rng, n)
            w = rng.choice([0.0, 1.0, -2.5, 12.0], n)
            active = rng.uniform(size=n) < 0.9
            priority = None if step % 2 else rng.choice([0.0, 1.0, 2.0], n)
            heading = None if step % 3 == 0 else poses[:, 2] + rng.normal(0.0, 1.0, n)
            p = poses.copy()
            if rng.uniform() < 0.1:
                p[int(rng.integers(0, n))] = np.nan  # not seen
            got = fast.apply(p, v, w, active, circles, rects, priority, heading)
            want = general(monkeypatch, slow.apply, p, v, w, active, circles, rects, priority,
                           heading)
            for a, b in zip(got, want, strict=True):
                assert same(a, b)
            poses = poses + rng.normal(0.0, [0.03, 0.03, 0.2], (n, 3))
    assert gate[1] > 300 and gate[0] - gate[1] > 100, gate


def test_safety_filter_gate_at_the_room_limit(monkeypatch):
    """Two robots head-on (and one before a wall) exactly where the need meets the room, and
    a hair either side of it: the gate decides as the general path does, or leaves it to it."""
    horizon, v = 0.3, 0.2
    reach = v * horizon
    for share in (1.0, 4.0, 4.0 / 3.0):
        for eps in (-1e-9, -1e-12, 0.0, 1e-12, 1e-9, 1e-6):
            gap = 0.21 + reach * share + eps
            poses = np.array([[0.0, 0.0, 0.0], [gap, 0.0, math.pi]])
            vv = np.array([v, v if share != 1.0 else 0.0])
            prio = None if share != 4.0 / 3.0 else np.array([1.0, 0.0])
            rect = np.array([[0.12 + reach + eps, -1.0, 0.5, 1.0]])
            for rects, pp in ((None, poses), (rect, poses[:1])):
                n = len(pp)
                fast, slow = SafetyFilter(np.full(n, 0.09)), SafetyFilter(np.full(n, 0.09))
                args = (pp, vv[:n], np.zeros(n), np.ones(n, bool), None, rects,
                        None if prio is None else prio[:n])
                got = fast.apply(*args)
                want = general(monkeypatch, slow.apply, *args)
                for a, b in zip(got, want, strict=True):
                    assert same(a, b)


def test_neighbour_gate_at_the_influence_distance(monkeypatch):
    """Two robots exactly at the orbit's influence distance (and a hair inside and outside),
    one closing on the other: the same weights as the general path."""
    orbit = 0.09 + 0.09 + 0.05
    for eps in (-1e-9, -1e-15, 0.0, 1e-15, 1e-9):
        poses = np.array([[0.0, 0.0, 0.0], [orbit + 0.3 + eps, 0.0, math.pi]])
        args = (poses, np.array([0.0, math.pi]), np.zeros(2), np.array([0.2, 0.2]),
                np.ones(2, bool))
        fast, slow = NeighbourField(np.full(2, 0.09)), NeighbourField(np.full(2, 0.09))
        got = fast.blend(*args)
        want = general(monkeypatch, slow.blend, *args)
        for a, b in zip(got, want, strict=True):
            assert same(a, b)


@pytest.mark.parametrize("n", [9, 12, 20])
def test_beyond_small_team_only_the_general_path_runs(monkeypatch, n):
    def refuse(*args, **kwargs):
        raise AssertionError("a gate ran beyond SMALL_TEAM")

    for cls, name in ((ObstacleField, "_field_quiet"), (NeighbourField, "_neighbours_quiet"),
                      (SafetyFilter, "_safety_quiet")):
        monkeypatch.setattr(cls, name, refuse)
    rng = np.random.default_rng(n)
    radius = np.full(n, 0.09)
    poses = scene(rng, n, CIRCLES, RECTS)
    theta, weight = ObstacleField(CIRCLES, RECTS, radius).blend(poses, poses[:, 2])
    NeighbourField(radius).blend(poses, theta, weight, speeds(rng, n), np.ones(n, bool))
    SafetyFilter(radius).apply(poses, speeds(rng, n), np.zeros(n), np.ones(n, bool), CIRCLES,
                               RECTS)
