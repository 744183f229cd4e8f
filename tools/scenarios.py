"""Seeded random missions on simulated time: collisions, stuck runs, switch and recovery times.

Each scenario draws a team (3-5 robots), a path (circle, figure-eight or a looped waypoint
path), a formation, 1-3 posts near the path, one or two formation switches and, in every
other scenario, a robot lost for a while and brought back. A run is stuck when its robots never
come within 5 cm of their slots after its last event, or when a robot's stall (below) of 20 s
or more lasts to the run's end. A switch, recovery or re-join that never
settled (every robot within 2 cm of its slot) counts as unsettled when it began 20 s or more
before the run's end (OPEN_WINDOW_S); one begun later and still settling at the end is counted
apart, as open at the end (`switches_open_at_end`, ...), and its line says OPEN-AT-END.

Stalls are judged on the ground truth, apart from the product's own deadlock rule: a robot in
the formation more than STALL_FAR_M (10 cm) from its slot is stalled until it is
STALL_PROGRESS_M (5 cm) closer than it was, or leaves the formation; each line names the
longest stall of the run (`stall 12.3 s r2@40.0`). A stall of OPEN_WINDOW_S or more that lasts
to the run's end makes the run STUCK (the robot was never freed); a run with one of
OPEN_WINDOW_S or more that ended is counted in `stalls_over_window` (freed, but late).
`stall_s_max` is the longest.

A run whose summary says `settled: false` (the team never all within 5 cm of its slots for
good, so its RMS is over the whole flight, reshuffles included) is marked NOT-SETTLED and
counted in `runs_not_settled`; `formation_rms_m_p90` and `_max` go with the median. Each
line's `hold` and `formation_rms_holding_m_median` / `_max` are the RMS over the robots holding
their slots (summary.json's `formation_rms_holding_m`: no reshuffle, re-join, pin or route).

`--hard-every N` makes every N-th scenario one of the hard family (nxtform.scenario.random:
3-8 robots, a corridor with posts at its mouth, a wide formation whose slots would leave the
arena, two robots lost at once, obstacles dropped just ahead of the team); hard draws the
product would refuse before take-off are drawn again and counted (`hard_redrawn_refused`).
The other scenarios are the same missions as without it, so old figures stay comparable.

    python tools/scenarios.py --count 50 [--seed 0] [--duration 60] [--keep DIR] [--sim full]
                              [--jobs N] [--hard-every N] [--only K[,K...]]

`--jobs N` (default: every core) flies N missions at a time, each in a worker process; lines
and figures come in mission order, the same as with `--jobs 1`. A mission that fails (an
exception, or nxtform fly exiting non-zero) is its own ERROR line and counted in `errors`.

`--sim direct` (the default) flies the control law in process (true poses with noise, about 6x
real time); `--sim full` flies each mission through the whole loop on held time (the world
process, pixels, tracker, mock bricks on ptys, events acted out by the world), about 1.7x.

Last line: {"bench": "scenarios", "runs": .., "collisions": .., "stuck": .., ...}
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from nxtform.cli import main as nxtform_main
from nxtform.control.formation import load_formations
from nxtform.geometry import Array
from nxtform.runtime.flight import FlightParts
from nxtform.scenario.random import Redrawn, draw_mission
from nxtform.scenario.random import make_mission as random_mission

FORMATION_SPECS = load_formations("configs/formations.yaml")
V_MAX = FlightParts.v_max or 0.35
STUCK_M = 0.05
STALL_FAR_M = 0.10
STALL_PROGRESS_M = 0.05
# A switch, recovery or re-join still settling when the run ends is "unsettled" only if it
# began at least this long before the end; one begun later is "open at the end" and counted
# on its own (`*_open_at_end`): the run ended before it could finish, which is not the same
# failure (most settle in 3-20 s; the ones that never do are the ones that matter).
OPEN_WINDOW_S = 20.0
KINDS = (("switch_time_s", "formation_switches"), ("recovery_time_s", "recoveries"),
         ("rejoin_time_s", "rejoins"))


def open_flags(s: dict[str, Any], key: str, starts: str) -> list[bool]:
    """Per transition of one kind: whether it is still settling when the run ended and began
    less than OPEN_WINDOW_S before that (a summary without start times: none is)."""
    times = s.get(key, [])
    begun = [x["t_s"] for x in s.get(starts, [])]
    if len(begun) != len(times):
        return [False] * len(times)
    end = float(s["duration_s"])
    return [d is None and t > end - OPEN_WINDOW_S for d, t in zip(times, begun, strict=True)]


def unsettled_count(s: dict[str, Any], key: str, starts: str) -> tuple[int, int]:
    """(unsettled, open at the end) of one kind of transition in one run's summary."""
    times = s.get(key, [])
    opened = open_flags(s, key, starts)
    late = sum(opened)
    return sum(d is None for d in times) - late, late


def longest_stall(telemetry: Path) -> dict[str, Any]:
    """The run's longest stall on the ground truth (telemetry.csv's e_slot, the distance of
    the true pose to the slot): {"s": its length, "robot", "t_s": when it began, "to_end":
    whether it lasted to the run's last row, "to_end_s" and "freed_s": the longest of the
    stalls that lasted to the end and of those that ended}; lengths 0.0 when none.

    Robot i is stalled from tick k, where it is active and e_k > STALL_FAR_M, until the first
    later tick where it is inactive or e < e_k - STALL_PROGRESS_M (or the run's end)."""
    with telemetry.open(newline="") as f:
        rows = list(csv.DictReader(f))
    names = list(dict.fromkeys(r["robot"] for r in rows))
    n = len(names)
    best: dict[str, Any] = {"s": 0.0, "robot": None, "t_s": None, "to_end": False,
                            "to_end_s": 0.0, "freed_s": 0.0}
    if n == 0:  # no tick was flown
        return best
    t = np.array([float(r["t"]) for r in rows[::n]])
    err = np.array([float(r["e_slot"]) for r in rows]).reshape(-1, n)
    active = np.array([r["active"] == "1" for r in rows]).reshape(-1, n)
    for j, name in enumerate(names):
        e = np.where(active[:, j], err[:, j], -np.inf)  # a robot out of the formation: freed
        end = _first_closer(e, STALL_PROGRESS_M)
        length = np.where(e > STALL_FAR_M, t[np.minimum(end, len(t) - 1)] - t, 0.0)
        open_ = end >= len(t)
        best["to_end_s"] = max(best["to_end_s"], round(float(length[open_].max(initial=0.0)), 2))
        best["freed_s"] = max(best["freed_s"], round(float(length[~open_].max(initial=0.0)), 2))
        k = int(length.argmax())
        if length[k] > best["s"]:
            best.update(s=round(float(length[k]), 2), robot=name, t_s=round(float(t[k]), 2),
                        to_end=bool(open_[k]))
    return best


def _first_closer(e: Array, by: float, block: int = 256) -> Array:
    """Per tick k, the first later tick whose value is below e[k] - by, or len(e) if none:
    compared a block of ticks at a time against all later ones (memory block x len(e))."""
    n = len(e)
    out = np.full(n, n)
    later = np.arange(n)
    for k0 in range(0, n, block):
        k = np.arange(k0, min(k0 + block, n))
        hit = (e[None, :] < (e[k] - by)[:, None]) & (later[None, :] > k[:, None])
        found = hit.any(axis=1)
        out[k[found]] = hit[found].argmax(axis=1)
    return out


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
        code, err = proc.returncode, proc.stderr
    else:
        out, errs = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(errs):
            code = nxtform_main(args)
        err = errs.getvalue()
    if code != 0:
        last = err.strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"{path}: nxtform fly exited {code}: {last[0][:300]}")
    return json.loads((folder / "run" / "summary.json").read_text())


def fly_job(job: tuple[int, dict[str, Any], Path, int, str]) -> dict[str, Any]:
    """One mission of a sweep, in a worker or in process: {"k", "summary"} or, when flying it
    raised, {"k", "error"} (its last line), so one bad mission is a line, not the sweep's end."""
    k, mission, folder, seed, sim = job
    try:
        summary = run_one(mission, folder, seed, sim)
        return {"k": k, "summary": summary,
                "stall": longest_stall(folder / "run" / "telemetry.csv")}
    except (Exception, SystemExit) as exc:  # any failure of one mission is its own line
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return {"k": k, "error": tb}


def outcomes(jobs: list[tuple[int, dict[str, Any], Path, int, str]], workers: int
             ) -> Iterator[dict[str, Any]]:
    """The missions' outcomes in mission order, flown `workers` at a time (spawned worker
    processes: no loop threads or state forked from this one), or in process for 1."""
    if workers <= 1:
        yield from map(fly_job, jobs)
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        yield from pool.map(fly_job, jobs)


def _median(values: list[float]) -> float | None:
    return round(statistics.median(values), 3) if values else None


def _quantile(values: list[float], q: float) -> float | None:
    """The q-quantile (q in tenths) of `values`, within their range; None for fewer than 2."""
    if len(values) < 2:
        return None
    return round(float(statistics.quantiles(values, n=10, method="inclusive")[int(q * 10) - 1]),
                 3)


def unsettled_figures(summaries: list[dict[str, Any]]) -> dict[str, int]:
    """Per kind: transitions never settled though begun OPEN_WINDOW_S or more before the end,
    and those begun later and still settling when the run ended."""
    out: dict[str, int] = {}
    for (key, starts), name in zip(KINDS, ("switches", "recoveries", "rejoins"), strict=True):
        pairs = [unsettled_count(s, key, starts) for s in summaries]
        out[f"{name}_unsettled"] = sum(u for u, _ in pairs)
        out[f"{name}_open_at_end"] = sum(o for _, o in pairs)
    return out


def mission_line(k: int, name: str, outcome: dict[str, Any]) -> tuple[str, bool]:
    """The table's line for one mission, and whether its robots were stuck."""
    if "error" in outcome:
        return f"{k:3d} {name:>12} ERROR {outcome['error']}", False
    s = outcome["summary"]
    closest = s["closest_to_slots_after_last_event_m"]
    stall = outcome["stall"]
    stuck = (closest is None or closest > STUCK_M
             or stall["to_end_s"] >= OPEN_WINDOW_S)
    clearance = s["min_obstacle_clearance_m"]
    counts = [unsettled_count(s, key, starts) for key, starts in KINDS]
    unsettled = ("  UNSETTLED" if any(u for u, _ in counts) else "") + (
        "  OPEN-AT-END" if any(o for _, o in counts) else "")
    line = (
        f"{k:3d} {s['mission']:>12} robots {s['robots']} {s['formation']:>8} collisions "
        f"{s['collisions']} min pair {s['min_pair_distance_m']:.3f} m clearance "
        f"{clearance if clearance is not None else math.nan:.3f} m rms "
        f"{100 * (s['formation_rms_m'] or 0):.1f} cm hold "
        f"{100 * (s.get('formation_rms_holding_m') or 0):.1f} cm switch {s['switch_time_s']} "
        f"recovery {s['recovery_time_s']} stall {stall['s']:.1f} s"
        + (f" {stall['robot']}@{stall['t_s']:.1f}" if stall["robot"] else "")
        + f"{'  STUCK' if stuck else ''}{unsettled}"
        + ("" if s["settled"] else "  NOT-SETTLED")
    )
    return line, stuck


def figures(rows: list[tuple[dict[str, Any], bool, dict[str, Any]]], errors: int, hard: int,
            redrawn: Redrawn) -> dict[str, Any]:
    """The sweep's last line (without its wall time): counts and medians over flown missions."""
    summaries = [s for s, _, _ in rows]
    stalls = [st for _, _, st in rows]
    switches = [x for s in summaries for x in s["switch_time_s"] if x is not None]
    recoveries = [x for s in summaries for x in s["recovery_time_s"] if x is not None]
    rejoins = [x for s in summaries for x in s.get("rejoin_time_s", []) if x is not None]
    clearances = [s["min_obstacle_clearance_m"] for s in summaries
                  if s["min_obstacle_clearance_m"] is not None]
    pairs = [s["min_pair_distance_m"] for s in summaries]
    rms = [s["formation_rms_m"] for s in summaries if s["formation_rms_m"] is not None]
    hold = [s["formation_rms_holding_m"] for s in summaries
            if s.get("formation_rms_holding_m") is not None]
    return {
        "bench": "scenarios",
        "runs": len(rows),
        "collisions": sum(s["collisions"] for s in summaries),
        "stuck": sum(stuck for _, stuck, _ in rows),
        "stall_s_max": max((st["s"] for st in stalls), default=None),
        "stalls_over_window": sum(st["freed_s"] >= OPEN_WINDOW_S for st in stalls),
        "min_pair_distance_m": round(min(pairs), 4) if pairs else None,
        "min_obstacle_clearance_m": round(min(clearances), 4) if clearances else None,
        "formation_rms_m_median": _median(rms),
        "formation_rms_m_p90": _quantile(rms, 0.9),
        "formation_rms_m_max": round(max(rms), 4) if rms else None,
        "formation_rms_holding_m_median": _median(hold),
        "formation_rms_holding_m_max": round(max(hold), 4) if hold else None,
        "runs_not_settled": sum(not s["settled"] for s in summaries),
        "switch_time_s_median": _median(switches),
        "switch_time_s_p90": _quantile(switches, 0.9),
        "switch_time_s_max": round(max(switches), 3) if switches else None,
        "recovery_time_s_median": _median(recoveries),
        "rejoin_time_s_median": _median(rejoins),
        "rejoin_time_s_max": round(max(rejoins), 3) if rejoins else None,
        **unsettled_figures(summaries),
        "errors": errors,
        "hard": hard,
        "hard_redrawn_refused": redrawn.refused,
        "hard_redrawn_too_fast": redrawn.too_fast,
        "hard_redrawn_start_off_arena": redrawn.start_off_arena,
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep each run's folder here")
    ap.add_argument("--sim", choices=("direct", "full"), default="direct",
                    help="the law alone in process, or the whole loop on held time")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="missions flown at a time, each in a worker process (default: cores)")
    ap.add_argument("--hard-every", type=int, default=0, metavar="N",
                    help="every N-th scenario from the hard family (default 0: none)")
    ap.add_argument("--only", type=lambda s: [int(k) for k in s.split(",")], default=None,
                    metavar="K[,K...]",
                    help="fly only these scenarios of the sweep (same draws as in the whole "
                         "sweep of --count, --seed and --hard-every: to reproduce one)")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    root = args.keep or Path(tempfile.mkdtemp(prefix="nxtform-scenarios-"))
    t0 = time.perf_counter()
    jobs, redrawn, names = [], Redrawn(), {}
    for k in range(args.count):
        if args.only is not None and k not in args.only:
            continue
        mission, r = draw_mission(k, args.seed, args.duration, FORMATION_SPECS, V_MAX,
                                  args.hard_every)
        redrawn.refused += r.refused
        redrawn.too_fast += r.too_fast
        redrawn.start_off_arena += r.start_off_arena
        names[k] = mission["name"]
        jobs.append((k, mission, root / f"{k:03d}", args.seed + k, args.sim))
    rows, errors = [], 0
    for outcome in outcomes(jobs, args.jobs):
        k = outcome["k"]
        line, stuck = mission_line(k, names[k], outcome)
        print(line, file=sys.stderr, flush=True)
        if "error" in outcome:
            errors += 1
        else:
            rows.append((outcome["summary"], stuck, outcome["stall"]))
    hard = sum(name.startswith("hard-") for name in names.values())
    result = figures(rows, errors, hard, redrawn)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
