"""A dry run's true poses, from the world process after the run, for the figures only.

The world samples them on its own grid (truth.csv); the run's recorder gets them interpolated to
its tick times in place of the tracker's estimates, and telemetry gets its true-pose columns.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nxtform.geometry import wrap
from nxtform.runtime.report import RunRecorder
from nxtform.runtime.telemetry import fill_true_poses
from nxtform.simlink.world import WorldInfo, world_request
from nxtform.timebase import s_to_ns


def truth_recorder(rec: RunRecorder, info: WorldInfo, out: Path, t_start: float,
                   on_truth: Callable[[Callable[[np.ndarray], np.ndarray]], object] | None = None
                   ) -> tuple[RunRecorder, dict[str, Any]]:
    """The run's recorder with the world's true poses (interpolated to the tick times) in place
    of the tracker's, and the world's own figures for the run's time window. `on_truth` is given
    the true poses as a function of run-clock times (s), for run.mcap."""
    t_abs = t_start + np.asarray(rec.t)
    world = world_request(info, {"cmd": "truth", "t_from_ns": s_to_ns(float(t_abs[0]) - 0.05),
                                 "t_to_ns": s_to_ns(float(t_abs[-1]) + 0.05),
                                 "out": str(out.resolve())},
                          timeout_s=10.0)
    ts, poses = read_truth(out / "truth.csv", rec.names)
    truth = interpolate_poses(ts, poses, t_abs)
    if on_truth is not None:
        on_truth(lambda t: interpolate_poses(ts, poses, t))
    if (out / "telemetry.csv").exists():  # the true-pose columns, known only now
        fill_true_poses(out / "telemetry.csv",
                        lambda t: interpolate_poses(ts, poses, t_start + t), rec.names)
    out_rec = RunRecorder(rec.names)
    out_rec.t = list(rec.t)
    out_rec.poses = list(truth)
    out_rec.slots, out_rec.target = rec.slots, rec.target
    out_rec.active, out_rec.saturation = rec.active, rec.saturation
    out_rec.latency_s = rec.latency_s
    out_rec.holding = rec.holding
    return out_rec, world


def read_truth(path: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """truth.csv (t, robot, x, y, theta) -> times (T,) and poses (T, N, 3) in `names` order."""
    index = {name: i for i, name in enumerate(names)}
    rows: dict[float, np.ndarray] = {}
    for line in path.read_text(encoding="utf-8").splitlines()[1:]:
        t, robot, x, y, th = line.split(",")
        if robot in index:
            row = rows.setdefault(float(t), np.full((len(names), 3), np.nan))
            row[index[robot]] = (float(x), float(y), float(th))
    ts = np.array(sorted(rows))
    if len(ts) < 2:
        raise ValueError(f"{path}: fewer than 2 samples")
    return ts, np.stack([rows[t] for t in ts])


def interpolate_poses(ts: np.ndarray, poses: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Poses (len(q), N, 3) at times q, linear in x, y and in the unwrapped heading."""
    out = np.empty((len(q), poses.shape[1], 3))
    for i in range(poses.shape[1]):
        out[:, i, 0] = np.interp(q, ts, poses[:, i, 0])
        out[:, i, 1] = np.interp(q, ts, poses[:, i, 1])
        th = np.interp(q, ts, np.unwrap(poses[:, i, 2]))
        out[:, i, 2] = wrap(th)
    return out
