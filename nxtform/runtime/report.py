"""What a run leaves behind besides telemetry: `summary.json` figures and `trajectories.png`
(drawn by `nxtform.runtime.reporting.trajectories`, as `nxtform report` draws it).

`RunRecorder` keeps, per tick, the poses the metrics are computed from (ground truth in a dry
run, the tracker's estimate on hardware), the slot references and the target. The summary's
formation figures are distances from robots to their slots after the formation has settled.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nxtform.geometry import Array
from nxtform.runtime.reporting.series import (
    SETTLE_THRESHOLD_M,
    Event,
    RunSeries,
    roster_events,
    shape_events,
    with_events,
)


@dataclass
class RunRecorder:
    """Per-tick arrays of a run, appended by the loop (copies, a few floats per robot)."""

    names: list[str]
    t: list[float] = field(default_factory=list)
    poses: list[Array] = field(default_factory=list)
    slots: list[Array] = field(default_factory=list)
    target: list[tuple[float, float]] = field(default_factory=list)
    active: list[Array] = field(default_factory=list)
    saturation: list[Array] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    # Per tick, the robots holding their slots (`Supervisor.holding`), when the loop gives it.
    holding: list[Array] = field(default_factory=list)

    def add(
        self,
        t: float,
        poses: Array,
        slots: Array,
        target: tuple[float, float],
        active: Array,
        saturation: Array,
        latency_s: float = math.nan,
        holding: Array | None = None,
    ) -> None:
        if holding is not None:
            self.holding.append(np.asarray(holding, dtype=bool).copy())
        self.t.append(t)
        self.poses.append(poses[:, :3].copy())
        self.slots.append(slots[:, :2].copy())
        self.target.append(target)
        self.active.append(active.copy())
        self.saturation.append(saturation.copy())
        self.latency_s.append(latency_s)

    def slot_errors(self) -> Array:
        """`(T, N)` distance of each robot from its slot; NaN where the robot was not active."""
        if not self.t:
            return np.zeros((0, len(self.names)))
        p = np.stack(self.poses)[:, :, :2]
        s = np.stack(self.slots)
        err = np.linalg.norm(p - s, axis=-1)
        return np.where(np.stack(self.active), err, np.nan)


def settle_time(t: Array, worst: Array, threshold: float = SETTLE_THRESHOLD_M) -> float | None:
    """First time from which the worst robot's slot error stays below threshold to the end."""
    if len(t) == 0:
        return None
    above = np.nonzero(~(worst < threshold))[0]
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    if last == len(t) - 1:
        return None
    return float(t[last + 1])


def formation_summary(rec: RunRecorder) -> dict[str, Any]:
    """Formation RMS and max after settling, settle time and saturation share."""
    t = np.asarray(rec.t)
    err = rec.slot_errors()
    if len(t) == 0:
        return {"formation_rms_m": None, "formation_max_m": None, "settle_time_s": None}
    worst = np.nanmax(np.where(np.isnan(err), -np.inf, err), axis=1)
    ts = settle_time(t, worst)
    window = t >= ts if ts is not None else t >= t[0] + (t[-1] - t[0]) / 2
    e = err[window]
    e = e[~np.isnan(e)]
    sat = np.stack(rec.saturation)
    return {
        **holding_rms(rec, err, window),
        "formation_rms_m": float(np.sqrt(np.mean(e**2))) if e.size else None,
        "formation_max_m": float(e.max()) if e.size else None,
        "settle_time_s": None if ts is None else ts - float(t[0]),
        "settled": ts is not None,
        "saturated_fraction": float(np.mean(sat < 0.999)),
    }


def holding_rms(rec: RunRecorder, err: Array, window: Array) -> dict[str, Any]:
    """Formation RMS over the window `(T,)` split by state (docs/telemetry.md): robots holding
    their slots, and the others in the formation (re-joining, pinned, routed round a wall);
    empty when the loop did not record the state on every tick."""
    if len(rec.holding) != len(rec.t) or not rec.t:
        return {}
    hold = np.stack(rec.holding)[window]
    e = err[window]
    flown = ~np.isnan(e)

    def rms(mask: Array) -> float | None:
        x = e[mask & flown]
        return float(np.sqrt(np.mean(x**2))) if x.size else None

    return {"formation_rms_holding_m": rms(hold), "formation_rms_off_slot_m": rms(~hold)}


def closest_approach_after(rec: RunRecorder, t_from: float) -> float | None:
    """Smallest, over ticks from t_from on, of the worst present robot's slot error: below
    5 cm means the team got back into formation after the last event (not stuck)."""
    t = np.asarray(rec.t)
    if len(t) == 0 or t[-1] < t_from:
        return None
    err = rec.slot_errors()[t >= t_from]
    worst = np.nanmax(np.where(np.isnan(err), -np.inf, err), axis=1)
    return float(worst.min())


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def series_from_recorder(rec: RunRecorder, events: Sequence[Event] | None = None) -> RunSeries:
    """The recorder's arrays as the plots take them. Its events: those given (the mission's,
    the supervisor's) or else those the arrays show (a robot dropped or taken back, a change
    of the formation's shape)."""
    n = len(rec.names)
    t = np.asarray(rec.t, dtype=float)
    if len(t) == 0:
        z = np.zeros((0, n, 2))
        return RunSeries(list(rec.names), t, z, z.copy(), None, np.zeros((0, n), bool),
                         np.zeros((0, n)), np.zeros((0, n)))
    active = np.stack(rec.active).astype(bool)
    slots = np.stack(rec.slots)
    s = RunSeries(list(rec.names), t, np.stack(rec.poses)[:, :, :2], slots,
                  np.asarray(rec.target, dtype=float), active, np.stack(rec.saturation),
                  rec.slot_errors())
    found = (list(events) if events is not None
             else roster_events(s.t, active, s.names) + shape_events(s.t, active, slots))
    return with_events(s, found)


def flight_events(rec: RunRecorder, transitions: Sequence[Any],
                  mission: Sequence[Any] = ()) -> list[Event]:
    """A flight's events for its plot: losses and restores as the roster shows them, every
    switch the supervisor made (the operator's and the look-ahead's, `Transition`s, with
    its reason), and the mission's obstacles where they were put down (`MissionEvent`s)."""
    n = len(rec.names)
    t = np.asarray(rec.t, dtype=float)
    active = np.stack(rec.active).astype(bool) if len(t) else np.zeros((0, n), bool)
    found = roster_events(t, active, list(rec.names))
    found += [Event(float(tr.t_start), "switch", _switched_to(tr.detail))
              for tr in transitions if tr.kind == "switch"]
    found += [Event(float(ev.at_s), "obstacle", "obstacle",
                    centre=(ev.obstacle.x, ev.obstacle.y), radius=ev.obstacle.radius)
              for ev in mission if ev.kind == "add_obstacle" and ev.obstacle is not None]
    return found


def _switched_to(detail: str) -> str:
    """A switch's short label: the shape it went to ("wedge@1.00 -> column@0.70 (look-ahead)"
    gives "column@0.70"), short enough not to cover the others on the floor."""
    return detail.split("->")[-1].split("(")[0].strip() or detail


def plot_trajectories(rec: RunRecorder, path: str | Path, title: str = "",
                      events: Sequence[Event] | None = None) -> None:
    """The floor (target, robots' tracks, the formation at instants, the events where they
    happened) and each robot's slot error over time with the events' times."""
    from nxtform.runtime.reporting import trajectories

    trajectories.save(trajectories.render(series_from_recorder(rec, events), title), path)


def percentile_ms(values: list[float], q: float) -> float | None:
    """The q-th percentile of durations in seconds, in ms (None when none is finite)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q) * 1e3) if v.size else None


# What a run leaves in its folder, in the order a reader wants them named.
RUN_FILES = ("telemetry.csv", "run.mcap", "summary.json", "trajectories.png", "truth.csv",
             "world_summary.json", "scenario.json", "world.log")


def written_files(out: Path) -> list[str]:
    """The run's files that are there (a run that failed at start has only some of them)."""
    return [name for name in RUN_FILES if (out / name).exists()]


def print_summary(s: dict[str, Any], out: Path) -> None:
    """The run's two closing lines: its figures, and the files it wrote (those that exist)."""
    def f(key: str, scale: float = 1.0, unit: str = "") -> str:
        v = s.get(key)
        return "n/a" if v is None else f"{v * scale:.2f}{unit}"

    print(
        f"{s['status']}: formation RMS {f('formation_rms_m', 100, ' cm')}, "
        f"max {f('formation_max_m', 100, ' cm')}, settled after {f('settle_time_s', 1, ' s')}, "
        f"collisions {s['collisions']}, min pair distance {f('min_pair_distance_m', 1, ' m')}, "
        f"loop {f('loop_rate_hz', 1, ' Hz')}, deadline misses {s['deadline_misses']}, "
        f"tick p99 {f('tick_p99_ms', 1, ' ms')}\n"
        + (f"never seen by the camera: {', '.join(s['never_seen'])} (the formation figures are "
           "over the others; not settled)\n" if s.get("never_seen") else "")
        + f"wrote {out}/{', '.join(written_files(out))}"
    )


def draw_trajectories(rec: RunRecorder, out: Path, title: str,
                      events: Sequence[Event] | None = None) -> None:
    """out/trajectories.png; a failure is said in one line and never costs the summary."""
    try:
        plot_trajectories(rec, out / "trajectories.png", title, events)
    except Exception as exc:  # the plot is a convenience
        print(f"nxtform fly: could not draw trajectories.png: {exc}", file=sys.stderr)

