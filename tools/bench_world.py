"""World physics cost per 33-substep tick, scalar path against numpy path, by robot count.

    python tools/bench_world.py [--ticks 30] [--repeats 3] [--counts 1,2,4,...]

Both paths fly the same commands (random powers with tacho limits every tick, the arena's walls
and an obstacle, robots packed so that contact checks find pairs) and must end bit-identical.
Costs are thread CPU time (the machine may be shared), best of `repeats`. The crossover is the
largest robot count up to which the scalar path is faster at every measured count;
hw_mock.world.SCALAR_MAX_ROBOTS is set from it. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hw_mock import world as world_mod
from hw_mock.world import MotorModel, RobotBody, World, WorldParams

TICK_S = 0.033  # 33 substeps of 1 ms


def make_world(n: int, physics: str) -> World:
    bodies = [RobotBody(f"r{i}") for i in range(n)]
    cols = max(1, int(np.ceil(np.sqrt(n))))
    start = np.array([[0.5 + 0.25 * (i % cols), 0.5 + 0.25 * (i // cols), 0.3 * i]
                      for i in range(n)])
    w = World(bodies, start, WorldParams(motor=MotorModel()), seed=1, t0=1000.0,
              physics=physics)
    w.set_obstacles(np.array([[2.0, 2.0, 0.1]]),
                    np.array([[-0.1, -0.1, 0.0, 5.0], [-0.1, -0.1, 5.0, 0.0]]))
    return w


def fly(w: World, ticks: int) -> float:
    """Thread CPU ms per tick of advance_to alone, commands set between ticks."""
    rng = np.random.default_rng(0)
    t, spent = w.t, 0
    for _ in range(ticks):
        w.set_powers(rng.uniform(-60, 60, (w.n, 2)))
        for i in range(w.n):
            p = float(w.power[i, 0])
            w.set_motor_power(i, 0, p, float(w.shaft_deg[i, 0]) + 200 * np.sign(p))
        t += TICK_S
        c0 = time.thread_time_ns()
        w.advance_to(t)
        spent += time.thread_time_ns() - c0
    return spent / ticks / 1e6


def measure(n: int, ticks: int, repeats: int) -> tuple[float, float, bool]:
    best = {"scalar": np.inf, "numpy": np.inf}
    worlds = {}
    for _ in range(repeats):
        for physics in best:
            w = worlds[physics] = make_world(n, physics)
            best[physics] = min(best[physics], fly(w, ticks))
    a, b = worlds["scalar"], worlds["numpy"]
    same = (np.array_equal(a.pose, b.pose) and np.array_equal(a.shaft_deg, b.shaft_deg)
            and np.array_equal(a._hist_pose, b._hist_pose) and a.collisions == b.collisions
            and a.min_pair_distance == b.min_pair_distance)
    return best["scalar"], best["numpy"], same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--counts", default="1,2,4,6,8,12,16,20,24,32,48,64")
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    rows = []
    print(f"{'robots':>6} {'scalar ms':>10} {'numpy ms':>10} {'ratio':>6}  bit-identical")
    for n in counts:
        s, v, same = measure(n, args.ticks, args.repeats)
        rows.append({"robots": n, "scalar_ms": round(s, 4), "numpy_ms": round(v, 4),
                     "identical": same})
        print(f"{n:6d} {s:10.3f} {v:10.3f} {v / s:6.2f}  {same}")
    crossover = 0
    for r in rows:
        if r["scalar_ms"] >= r["numpy_ms"]:
            break
        crossover = r["robots"]
    print(f"scalar faster up to {crossover} robots (measured counts); "
          f"SCALAR_MAX_ROBOTS = {world_mod.SCALAR_MAX_ROBOTS}")
    print(json.dumps({"crossover_robots": crossover,
                      "scalar_max_robots": world_mod.SCALAR_MAX_ROBOTS,
                      "ticks": args.ticks, "substeps_per_tick": round(TICK_S / 0.001),
                      "all_identical": all(r["identical"] for r in rows), "rows": rows}))


if __name__ == "__main__":
    main()
