"""Benchmark: how much faster than real time `--fast` flies the whole loop, on this machine.

Runs `nxtform fly --formation wedge --dry-run --fast --robots N --duration D` (the whole loop on
held time: world process, pixels, tracker, nxt-python, mock bricks on ptys) and, as the
baseline in the same run, the same mission with `--sim direct` (the control law alone, true
poses with noise, no camera or bricks), both in subprocesses as a user runs them. Real time is
1.0x by definition. Prints each run's wall time and speed (simulated seconds per wall second,
start-up included: the world process, connecting the links, warming the tracker; and the loop
alone, against a 1 s run of the same, which has the same start-up) and where the whole loop's
time goes: the tick (tracker, control, links, and the advance that waits for the
frame) and the world's share (each advance: barrier, physics, bricks, drawing a frame).
Last line: JSON `{"bench": "fast", "robots", "sim_s", "lockstep_x", "direct_x", ...}`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def fly(out: Path, robots: int, duration: float, sim: str) -> tuple[float, dict]:
    """One run; returns its wall time and its summary."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "nxtform", "fly", "--formation", "wedge", "--dry-run", "--fast",
         "--sim", sim, "--robots", str(robots), "--duration", str(duration), "--seed", "1",
         "--quiet", "--out", str(out), "--motors", str(out.parent / "none.yaml")],
        cwd=ROOT, capture_output=True, text=True, timeout=20 * duration + 120)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench_fast: {sim} run failed:\n{proc.stderr[-2000:]}")
    return wall, json.loads((out / "summary.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-fast-") as tmp:
        wall_ls, s_ls = fly(Path(tmp) / "lockstep", a.robots, a.duration, "full")
        wall_1, _ = fly(Path(tmp) / "lockstep-1s", a.robots, 1.0, "full")
        wall_d, s_d = fly(Path(tmp) / "direct", a.robots, a.duration, "direct")
    ls = s_ls["lockstep"]
    # The loop's own speed: the long run less a 1 s run (start-up and wrap-up are the same:
    # world process, links, tracker warm-up, truth, summary and plot).
    loop_x = (a.duration - 1.0) / max(1e-9, wall_ls - wall_1)
    result = {
        "bench": "fast", "robots": a.robots, "sim_s": a.duration,
        "lockstep_wall_s": round(wall_ls, 2), "direct_wall_s": round(wall_d, 2),
        "lockstep_x": round(a.duration / wall_ls, 2), "direct_x": round(a.duration / wall_d, 2),
        "realtime_x": 1.0, "lockstep_loop_x": round(loop_x, 2),
        "lockstep_fixed_s": round(wall_1 - 1.0 / loop_x, 2),
        "lockstep_tick_p50_ms": round(float(s_ls["tick_p50_ms"]), 2),
        "lockstep_advance_p50_ms": round(float(ls["advance_p50_ms"]), 2),
        "lockstep_advances_per_tick": round(ls["advances"] / max(1, s_ls["ticks"]), 2),
        "lockstep_barrier_timeouts": ls["barrier_timeouts"],
        "lockstep_rms_m": s_ls["formation_rms_m"], "direct_rms_m": s_d["formation_rms_m"],
    }
    print(f"whole loop on held time: {wall_ls:.1f} s wall for {a.duration:g} s "
          f"({result['lockstep_x']}x real time; the loop alone {result['lockstep_loop_x']}x "
          f"after {result['lockstep_fixed_s']} s of start-up and wrap-up; tick p50 "
          f"{result['lockstep_tick_p50_ms']} ms; the world's advances p50 "
          f"{result['lockstep_advance_p50_ms']} ms, {result['lockstep_advances_per_tick']} a tick)")
    print(f"direct (law only, no pixels or bricks): {wall_d:.1f} s wall "
          f"({result['direct_x']}x real time)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
