"""Benchmark: the whole loop in real time on this machine: deadline misses, latency, tick time.

Runs `nxtform fly --formation wedge --dry-run --robots N --duration D` (the whole loop in real
time: world process, pixels, tracker, nxt-python, mock bricks on ptys with Bluetooth timing) as
a user runs it, and prints its timing figures beside their budgets in the same run: the loop's
period (a tick must end within it) and the latency the control law is tuned for (frame capture
to command handed to the link, 15 ms). How well the team flies is not measured here but on held
time (tests/simlink/test_lockstep.py), where a busy machine changes nothing.
Last line: JSON `{"bench": "realtime", ...}`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LATENCY_BUDGET_MS = 15.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=30.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-rt-") as tmp:
        out = Path(tmp) / "run"
        proc = subprocess.run(
            [sys.executable, "-m", "nxtform", "fly", "--formation", "wedge", "--dry-run",
             "--robots", str(a.robots), "--duration", str(a.duration), "--rate", str(a.rate),
             "--seed", "1", "--quiet", "--out", str(out), "--motors", str(out / "none.yaml")],
            cwd=ROOT, capture_output=True, text=True, timeout=20 * a.duration + 120)
        if proc.returncode != 0:
            raise SystemExit(f"bench_realtime: the run failed:\n{proc.stderr[-2000:]}")
        s = json.loads((out / "summary.json").read_text())
    period_ms = 1e3 / a.rate
    links = s["links"].values()
    result = {
        "bench": "realtime", "robots": a.robots, "duration_s": a.duration,
        "period_ms": round(period_ms, 2), "latency_budget_ms": LATENCY_BUDGET_MS,
        "ticks": s["ticks"], "deadline_misses": s["deadline_misses"],
        "deadline_misses_after_startup": s["deadline_misses_after_startup"],
        "tick_p50_ms": round(s["tick_p50_ms"], 2), "tick_p99_ms": round(s["tick_p99_ms"], 2),
        "latency_p50_ms": round(s["latency_p50_ms"], 2),
        "latency_p99_ms": round(s["latency_p99_ms"], 2),
        "track_p99_ms": round(s["camera"]["track_p99_ms"], 2),
        "frames_used_per_tick": round(s["camera"]["frames_used"] / max(1, s["ticks"]), 3),
        "link_errors": sum(link["errors"] for link in links),
        "truth_samples": s["world"]["samples"], "scheduling": s["scheduling"],
    }
    print(f"real time, {a.robots} robots, {a.duration:g} s at {a.rate:g} Hz: "
          f"{result['deadline_misses']} deadline misses in {result['ticks']} ticks "
          f"({result['deadline_misses_after_startup']} after start-up); tick p50/p99 "
          f"{result['tick_p50_ms']}/{result['tick_p99_ms']} ms against a {period_ms:.1f} ms "
          f"period; latency p50/p99 {result['latency_p50_ms']}/{result['latency_p99_ms']} ms "
          f"against {LATENCY_BUDGET_MS:g} ms; {result['frames_used_per_tick']} frames a tick; "
          f"scheduling {result['scheduling']}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
