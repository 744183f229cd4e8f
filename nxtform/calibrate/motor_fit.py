"""Motor calibration from camera poses: body motion per held command -> wheel speeds -> a fit.

Each held command (a *segment*: both wheels at +p or -p, or a turn in place at -p/+p) gives one
body speed v and turn rate w from the tracked poses, once the motors have settled: w is the slope
of a straight-line fit of the unwrapped heading over time, v the slope of the distance travelled
along the heading (so that a slightly curved path, from two unequal motors, is not shortened to
its chord). v and w are linear in the two wheel speeds (`DriveBase.wheel_speeds`), so every
segment measures the left and the right wheel at once.

Per wheel, the model of `MotorCalibration` is fitted by least squares on the points above the
deadband: ``|speed_dps| = gain * (|power| - deadband)``, i.e. a line through (|p|, |speed|) whose
slope is the gain and whose zero crossing is the deadband. Points whose wheel barely turned
(below `min_speed_dps`) are left out: they are at or under the deadband and carry no slope; so
are points far off the first line (one pass), which a spoilt segment gives.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nxtform.drive.diffdrive import LEFT, RIGHT, DriveBase, MotorCalibration
from nxtform.geometry import Array

SIDES = ("left", "right")


class FitError(ValueError):
    """The measurements do not allow a fit (too few points, a motor turning the wrong way)."""


@dataclass(frozen=True)
class SegmentMotion:
    """A robot's body motion over one segment's measuring window, from tracked poses."""

    v_mps: float
    w_rad_s: float
    samples: int
    rms_path_m: float  # residual of the straight-line fit of distance along the path
    rms_heading_rad: float  # residual of the straight-line fit of the unwrapped heading


def segment_motion(t: Array, poses: Array) -> SegmentMotion:
    """Body v and w from poses `(K, 3)` at times `(K,)` (a straight-line fit of each over t).

    The path length is summed step by step along the mean heading of the step, as arcs, so a
    robot on an arc is measured along the arc. Needs at least 3 samples spanning some time.
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(t) != len(p):
        raise ValueError(f"{len(t)} times for {len(p)} poses")
    if len(t) < 3 or not np.ptp(t) > 0:
        raise FitError(f"need at least 3 poses over some time to measure motion, got {len(t)}")
    heading = np.unwrap(p[:, 2])
    mid = 0.5 * (heading[:-1] + heading[1:])
    # A step of an arc is a chord along the mean heading, shorter than the arc by sinc(dθ/2).
    arc = 1.0 / np.sinc(np.diff(heading) / (2 * np.pi))
    steps = (np.cos(mid) * np.diff(p[:, 0]) + np.sin(mid) * np.diff(p[:, 1])) * arc
    path = np.concatenate([[0.0], np.cumsum(steps)])
    tc = t - t.mean()
    design = np.column_stack([tc, np.ones_like(tc)])
    coef, *_ = np.linalg.lstsq(design, np.column_stack([path, heading]), rcond=None)
    resid = np.column_stack([path, heading]) - design @ coef
    rms = np.sqrt(np.mean(resid**2, axis=0))
    return SegmentMotion(float(coef[0, 0]), float(coef[0, 1]), len(t), float(rms[0]),
                         float(rms[1]))


def wheel_speeds_dps(motion: SegmentMotion, base: DriveBase) -> tuple[float, float]:
    """Left and right wheel speed, deg/s (robot frame, + forward), for a measured motion."""
    left, right = base.wheel_speeds(motion.v_mps, motion.w_rad_s)
    return math.degrees(left), math.degrees(right)


@dataclass(frozen=True)
class WheelFit:
    """One motor's fitted gain and deadband, with the residuals of the fit."""

    gain_dps_per_power: float
    deadband_power: float
    rms_residual_dps: float
    max_residual_dps: float
    points_used: int
    points_total: int
    outliers: int = 0  # moving points left out as off the line

    def speed_dps(self, power: Array) -> Array:
        """The fitted model: wheel speed (deg/s, signed) for powers."""
        p = np.asarray(power, dtype=float)
        return np.sign(p) * np.maximum(np.abs(p) - self.deadband_power, 0.0) * \
            self.gain_dps_per_power


def fit_wheel(powers: Sequence[float], speeds_dps: Sequence[float], *,
              min_speed_dps: float = 10.0, what: str = "motor") -> WheelFit:
    """Least-squares ``|speed| = gain * (|power| - deadband)`` on the points above the deadband.

    `what` names the motor in errors. A motor that turns against its power on most moving points
    is an error (wrong `motor_direction` or ports), not a fit.
    """
    p = np.asarray(powers, dtype=float)
    s = np.asarray(speeds_dps, dtype=float)
    if p.shape != s.shape:
        raise ValueError(f"{what}: {p.size} powers for {s.size} speeds")
    ok = np.isfinite(p) & np.isfinite(s) & (p != 0)
    moving = ok & (np.abs(s) >= min_speed_dps)
    backwards = moving & (np.sign(s) != np.sign(p))
    if moving.any() and backwards.sum() > moving.sum() / 2:
        raise FitError(
            f"{what} turns against its power on {int(backwards.sum())} of {int(moving.sum())} "
            "moving points: check left_port/right_port and motor_direction in the fleet file"
        )
    use = moving & ~backwards
    x, y = np.abs(p[use]), np.abs(s[use])
    if len(np.unique(x)) < 2:
        raise FitError(
            f"{what}: {len(np.unique(x))} power level(s) above the deadband moved the wheel "
            f"(over {min_speed_dps:g} deg/s); need 2 or more: add higher --powers"
        )
    design = np.column_stack([x, np.ones_like(x)])
    (gain, offset), *_ = np.linalg.lstsq(design, y, rcond=None)
    resid = y - design @ np.array([gain, offset])
    # One pass of outlier rejection: a point off the line by more than 3 % of its speed plus
    # 2 deg/s (and 5 robust sigmas) was spoilt (a motor that coasted, a robot held) and is left
    # out, if at least two levels remain.
    tol = np.maximum(0.03 * y + 2.0, 5 * 1.4826 * np.median(np.abs(resid)))
    inlier = np.abs(resid) <= tol
    if not inlier.all() and len(np.unique(x[inlier])) >= 2:
        x, y, design = x[inlier], y[inlier], design[inlier]
        (gain, offset), *_ = np.linalg.lstsq(design, y, rcond=None)
        resid = y - design @ np.array([gain, offset])
    if not gain > 0:
        raise FitError(f"{what}: wheel speed does not grow with power (slope {gain:.3g})")
    return WheelFit(
        gain_dps_per_power=float(gain),
        deadband_power=float(max(0.0, -offset / gain)),
        rms_residual_dps=float(np.sqrt(np.mean(resid**2))),
        max_residual_dps=float(np.max(np.abs(resid))),
        points_used=len(x),
        points_total=int(ok.sum()),
        outliers=int(use.sum()) - len(x),
    )


@dataclass
class RobotPoints:
    """The measurements of one robot: per segment its powers, kind and wheel speeds."""

    name: str
    kinds: list[str] = field(default_factory=list)
    powers: list[tuple[int, int]] = field(default_factory=list)  # commanded (left, right)
    wheels_dps: list[tuple[float, float]] = field(default_factory=list)  # measured (left, right)
    motions: list[SegmentMotion] = field(default_factory=list)

    def add(self, kind: str, left: int, right: int, motion: SegmentMotion,
            base: DriveBase) -> None:
        self.kinds.append(kind)
        self.powers.append((int(left), int(right)))
        self.wheels_dps.append(wheel_speeds_dps(motion, base))
        self.motions.append(motion)

    def side(self, side: int) -> tuple[Array, Array]:
        """(powers, speeds deg/s) of one wheel (LEFT or RIGHT) over all segments."""
        if not self.powers:
            return np.zeros(0), np.zeros(0)
        return (np.array([p[side] for p in self.powers], dtype=float),
                np.array([w[side] for w in self.wheels_dps], dtype=float))


@dataclass(frozen=True)
class MotorFitResult:
    """Fits of every robot's two motors, in fleet order, and the calibration they make."""

    names: list[str]
    fits: list[tuple[WheelFit, WheelFit]]
    points: list[RobotPoints]

    def calibration(self) -> MotorCalibration:
        gain = np.array([[f.gain_dps_per_power for f in pair] for pair in self.fits])
        dead = np.array([[f.deadband_power for f in pair] for pair in self.fits])
        return MotorCalibration(gain.reshape(-1, 2), dead.reshape(-1, 2))

    def report(self) -> str:
        """One line per motor: gain, deadband, residuals, points used."""
        lines = [f"{'robot':8} {'motor':5} {'gain dps/power':>14} {'deadband':>9} "
                 f"{'rms dps':>8} {'max dps':>8} {'points':>7}"]
        for name, pair in zip(self.names, self.fits, strict=True):
            for side, f in zip(SIDES, pair, strict=True):
                lines.append(
                    f"{name:8} {side:5} {f.gain_dps_per_power:14.3f} {f.deadband_power:9.2f} "
                    f"{f.rms_residual_dps:8.2f} {f.max_residual_dps:8.2f} "
                    f"{f.points_used:>3}/{f.points_total:<3}")
        return "\n".join(lines)


def fit_fleet(points: Sequence[RobotPoints], *, min_speed_dps: float = 10.0) -> MotorFitResult:
    """Fit both motors of every robot; the first failing motor raises FitError naming it."""
    fits = []
    for rp in points:
        pair = tuple(
            fit_wheel(*rp.side(side), min_speed_dps=min_speed_dps,
                      what=f"robot {rp.name} {SIDES[side]} motor")
            for side in (LEFT, RIGHT)
        )
        fits.append((pair[0], pair[1]))
    return MotorFitResult([rp.name for rp in points], fits, list(points))


def plot_fits(result: MotorFitResult, path: str | Path, title: str = "") -> None:
    """Measured |wheel speed| against |power| per robot and motor, with the fitted lines (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(result.names)
    cols = min(3, max(1, n))
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.6 * rows), squeeze=False)
    try:
        colours = {"left": "tab:blue", "right": "tab:orange"}
        marks = {"straight": "o", "turn": "^"}
        for k, (name, pair, rp) in enumerate(zip(result.names, result.fits, result.points,
                                                 strict=True)):
            ax = axes[k // cols][k % cols]
            top = max([abs(p) for pr in rp.powers for p in pr] + [10])
            grid = np.linspace(0.0, top, 200)
            for side, fit in zip((LEFT, RIGHT), pair, strict=True):
                label = SIDES[side]
                p, s = rp.side(side)
                kinds = np.array(rp.kinds)
                for kind, mark in marks.items():
                    sel = kinds == kind
                    ax.scatter(np.abs(p[sel]), np.abs(s[sel]), s=14, marker=mark,
                               color=colours[label], alpha=0.7,
                               label=f"{label} {kind}" if k == 0 else None)
                ax.plot(grid, fit.speed_dps(grid), color=colours[label], lw=1.2,
                        label=f"{label}: {fit.gain_dps_per_power:.2f} (|p|-"
                              f"{fit.deadband_power:.1f})")
            ax.set_title(name)
            ax.set_xlabel("|power|")
            ax.set_ylabel("|wheel speed|, deg/s")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper left")
        for k in range(n, rows * cols):
            axes[k // cols][k % cols].axis("off")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(str(path), dpi=90)
    finally:
        plt.close(fig)
