"""Seeded random missions on simulated time: collisions, stuck runs, switch and recovery times.

Each scenario draws a team (3-5 robots), a path (circle, figure-eight or a looped waypoint
path), a formation, 1-3 posts near the path, one or two formation switches and, in every
other scenario, a robot lost for a while and brought back. A run is stuck when its robots never
come within 5 cm of their slots after its last event.

    python tools/scenarios.py --count 50 [--seed 0] [--duration 60] [--keep DIR] [--sim full]

`--sim direct` (the default) flies the control law in process (true poses with noise, about 6x
real time); `--sim full` flies each mission through the whole loop on held time (the world
process, pixels, tracker, mock bricks on ptys, events acted out by the world), about 1.7x.

Last line: {"bench": "scenarios", "runs": .., "collisions": .., "stuck": .., ...}
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from nxtform.cli import main as nxtform_main
from nxtform.control.formation import load_formations
from nxtform.runtime.flight import FlightParts
from nxtform.scenario.random import make_mission as random_mission

FORMATION_SPECS = load_formations("configs/formations.yaml")
V_MAX = FlightParts.v_max or 0.35
STUCK_M = 0.05


def make_mission(k: int, seed: int, duration: float) -> dict[str, Any]:
    """Scenario k of `seed` with the shipped formations and the robots' top speed."""
    return random_mission(k, seed, duration, FORMATION_SPECS, V_MAX)


def run_one(mission: dict[str, Any], folder: Path, seed: int, sim: str = "direct"
            ) -> dict[str, Any]:
    """Fly one mission on simulated time; its summary.json. The whole loop runs as a user
    runs it, in a process of its own (it raises its loop thread's priority)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "mission.yaml"
    path.write_text(yaml.safe_dump(mission, sort_keys=False))
    args = ["fly", "--mission", str(path), "--dry-run", "--sim", sim, "--fast", "--quiet",
            "--seed", str(seed), "--out", str(folder / "run")]
    if sim == "full":
        proc = subprocess.run([sys.executable, "-m", "nxtform", *args,
                               "--motors", str(folder / "no-motors.yaml")],
                              capture_output=True, text=True, timeout=1200)
        code = proc.returncode
        if code != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
    else:
        with contextlib.redirect_stdout(io.StringIO()):
            code = nxtform_main(args)
    if code != 0:
        raise SystemExit(f"{path}: nxtform fly exited {code}")
    return json.loads((folder / "run" / "summary.json").read_text())


def _median(values: list[float]) -> float | None:
    return round(statistics.median(values), 3) if values else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep each run's folder here")
    ap.add_argument("--sim", choices=("direct", "full"), default="direct",
                    help="the law alone in process, or the whole loop on held time")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="nxtform-scenarios-"))
    rows = []
    t0 = time.perf_counter()
    for k in range(args.count):
        s = run_one(make_mission(k, args.seed, args.duration), root / f"{k:03d}", args.seed + k,
                    args.sim)
        closest = s["closest_to_slots_after_last_event_m"]
        stuck = closest is None or closest > STUCK_M
        rows.append((s, stuck))
        clearance = s["min_obstacle_clearance_m"]
        print(
            f"{k:3d} {s['mission']:>12} robots {s['robots']} {s['formation']:>8} collisions "
            f"{s['collisions']} min pair {s['min_pair_distance_m']:.3f} m clearance "
            f"{clearance if clearance is not None else math.nan:.3f} m rms "
            f"{100 * (s['formation_rms_m'] or 0):.1f} cm switch {s['switch_time_s']} "
            f"recovery {s['recovery_time_s']}{'  STUCK' if stuck else ''}",
            file=sys.stderr,
        )
    summaries = [s for s, _ in rows]
    switches = [x for s in summaries for x in s["switch_time_s"] if x is not None]
    recoveries = [x for s in summaries for x in s["recovery_time_s"] if x is not None]
    clearances = [s["min_obstacle_clearance_m"] for s in summaries
                  if s["min_obstacle_clearance_m"] is not None]
    result = {
        "bench": "scenarios",
        "runs": len(rows),
        "collisions": sum(s["collisions"] for s in summaries),
        "stuck": sum(stuck for _, stuck in rows),
        "min_pair_distance_m": round(min(s["min_pair_distance_m"] for s in summaries), 4),
        "min_obstacle_clearance_m": round(min(clearances), 4) if clearances else None,
        "formation_rms_m_median": _median([s["formation_rms_m"] for s in summaries
                                           if s["formation_rms_m"] is not None]),
        "switch_time_s_median": _median(switches),
        "switches_unsettled": sum(x is None for s in summaries for x in s["switch_time_s"]),
        "recovery_time_s_median": _median(recoveries),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
