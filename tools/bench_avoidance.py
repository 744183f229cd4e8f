"""Time the avoidance layer per tick: ObstacleField.blend + SafetyFilter.apply, 4/20/50 robots.

The scene is a busy one, so the timings are for the work done when avoidance matters: a grid
formation close to three circular obstacles and a corridor of two walls, with robots
0.25 m apart (inside each other's safety reach) driving across it. Each figure is the median
of many ticks (median: robust to the other core's load). Goals: 0.1 / 0.5 / 3 ms.

    python tools/bench_avoidance.py [--repeat 2000]

Last line: {"bench": "avoidance", "ms_per_tick": {"4": .., "20": .., "50": ..}}
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import numpy as np

from nxtform.control.avoidance import ObstacleField, SafetyFilter

CIRCLES = np.array([[1.2, 0.1, 0.12], [1.8, -0.4, 0.1], [0.6, 0.8, 0.15]])
RECTS = np.array([[0.0, -1.6, 3.0, -1.5], [0.0, 1.5, 3.0, 1.6]])


def scene(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses on a 0.25 m grid ahead of the obstacles, with noise; headings roughly +x."""
    side = math.ceil(math.sqrt(n))
    i = np.arange(n)
    poses = np.stack([0.9 - 0.25 * (i // side), 0.25 * (i % side) - 0.125 * side,
                      np.zeros(n)], axis=1)
    poses += rng.normal(0.0, [0.03, 0.03, 0.3], (n, 3))
    v = rng.uniform(0.05, 0.3, n)
    w = rng.uniform(-1.0, 1.0, n)
    return poses, v, w


def time_ms(fn: Callable[[], object], repeat: int) -> float:
    """Median of `repeat` calls, milliseconds."""
    samples = np.empty(repeat)
    for k in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples[k] = time.perf_counter() - t0
    return float(np.median(samples) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    result: dict[str, float] = {}
    for n in (4, 20, 50):
        radius = np.full(n, 0.09)
        field = ObstacleField(CIRCLES, RECTS, radius)
        safety = SafetyFilter(radius)
        active = np.ones(n, dtype=bool)
        poses, v, w = scene(n, rng)
        theta_d = poses[:, 2] + rng.normal(0.0, 0.1, n)

        def blend(poses=poses, theta_d=theta_d, field=field) -> np.ndarray:
            return field.blend(poses, theta_d)[1]

        def apply(poses=poses, v=v, w=w, active=active, safety=safety) -> np.ndarray:
            return safety.apply(poses, v, w, active, CIRCLES, RECTS)[2]

        def tick(blend=blend, apply=apply) -> tuple[np.ndarray, np.ndarray]:
            return blend(), apply()

        weight, limited = tick()
        ms = time_ms(tick, args.repeat)
        result[str(n)] = round(ms, 4)
        print(f"{n:3d} robots: {ms:7.4f} ms/tick (blend {time_ms(blend, args.repeat):.4f}, "
              f"filter {time_ms(apply, args.repeat):.4f}; median of {args.repeat}; "
              f"{int((weight > 0).sum())} robots in an obstacle's field, "
              f"{int(limited.sum())} limited by the filter)")
    print(json.dumps({"bench": "avoidance", "ms_per_tick": result}))


if __name__ == "__main__":
    main()
