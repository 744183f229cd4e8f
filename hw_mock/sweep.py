"""Blind-spot sweeps: the fleet's markers held still on a grid, moved together through one grid
cell in fine steps and turned through every heading, drawn by the synthetic camera over the
range of its blur and exposure, with what each frame holds and a scorer of detections.

A marker's chance of being read depends on where its modules fall on the pixel grid, so one
view is not a test: every marker of a grid of up to 39 (ids 1..39, one fleet) takes every
offset of its cell, so each id is seen at every sub-pixel phase and heading of the sweep.
Used by tests/vision/test_blind_spot.py and `tools/bench_tracker.py --sweep`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw_mock.camera import CameraEffects, FrameTruth, SyntheticCamera, accuracy_camera
from nxtform.config import FleetConfig, load_arena, mock_fleet
from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration, default_camera

ARENA_FILE = Path(__file__).resolve().parents[1] / "configs" / "arena.yaml"
GAIN_PERIOD_S = 4.0  # the brightness drift's period; a frame drawn at t = 1 s has its peak


@dataclass(frozen=True)
class SweepView:
    """A camera and a grid of `cols` x `rows` markers of one size and height, `pitch_m` apart
    from `origin` (the first marker's centre at offset zero)."""

    name: str
    camera: str  # "loop": the dry run's default_camera(); "accuracy": accuracy_camera()
    marker_size_m: float
    cols: int
    rows: int
    origin: tuple[float, float]
    marker_height_m: float = 0.12
    pitch_m: float = 0.24

    def calibration(self) -> CameraCalibration:
        """The view's camera."""
        return default_camera() if self.camera == "loop" else accuracy_camera()

    def fleet(self) -> FleetConfig:
        """One robot a grid point, ids 1..cols*rows."""
        return mock_fleet(self.cols * self.rows, marker_size_m=self.marker_size_m,
                          marker_height_m=self.marker_height_m)

    def centres(self) -> Array:
        """Grid points (N, 2), row by row."""
        gx, gy = np.meshgrid(self.origin[0] + self.pitch_m * np.arange(self.cols),
                             self.origin[1] + self.pitch_m * np.arange(self.rows))
        return np.column_stack([gx.ravel(), gy.ravel()])

    def band(self) -> tuple[float, float, float, float]:
        """The floor the sweep covers, x0, x1, y0, y1 (every point of it some marker's centre
        at some offset)."""
        x0, y0 = self.origin
        return (x0, x0 + self.cols * self.pitch_m, y0, y0 + self.rows * self.pitch_m)


@dataclass(frozen=True)
class Condition:
    """How the camera draws: lens blur (Gaussian sigma, px), gain (the frame's brightness,
    as the camera's drift and exposure change it) and motion during the exposure."""

    name: str
    blur_px: float = 0.5
    gain: float = 1.0
    speed_mps: float = 0.0
    exposure_s: float = 0.004


# The fleet's marker sizes (8 cm in configs/fleet.yaml, 5 cm in the accuracy set-up) at its
# marker height; the 8 cm on the dry run's camera is the smallest (about 19 px, 3.1 px a
# module). 5 cm on that camera (12 px) is below the tracker's range.
VIEWS = {
    v.name: v for v in (
        SweepView("loop-8cm", "loop", 0.08, 13, 3, (0.45, 0.96)),
        SweepView("accuracy-8cm", "accuracy", 0.08, 10, 3, (0.8, 1.14)),
        SweepView("accuracy-5cm", "accuracy", 0.05, 10, 3, (0.8, 1.14)),
    )
}
# The synthetic camera's range: its lens blur of 0.5 px, sharper and softer; its brightness
# drift at both ends (8 %); and a robot at the tracker's top speed (1 m/s) smeared over a
# 4 ms exposure (0.9 px on the dry run's camera).
CONDITIONS = {
    c.name: c for c in (
        Condition("nominal"),
        Condition("sharp-bright", blur_px=0.3, gain=1.08),
        Condition("soft-dark", blur_px=0.8, gain=0.92),
        Condition("moving", speed_mps=1.0),
    )
}


# The path changes a marker's velocity by at most a quarter of a step a frame (0.5 cm at 2 cm
# steps), as a robot could: the tracker follows a robot from its prediction, which a sudden
# reversal (28 mm off) defeats for every marker at once; it would then measure them all again.
# A U-turn from a row's end to the next row's start: x velocity from +1 to -1 step a frame.
_U_VX = np.array([0.875, 0.625, 0.375, 0.125, -0.125, -0.375, -0.625, -0.875])
_U_VY = np.sin(np.pi * (np.arange(8) + 0.5) / 8)
_U_VY = _U_VY / _U_VY.sum()
# Slowing down past a walk's end and coming back to it (in steps along the last step).
_STOP = (0.75, 1.25, 1.5)
_BACK = (1.25, 0.75)


def cell_walk(pitch_m: float = 0.24, step_m: float = 0.02) -> Array:
    """Offsets (K, 2) covering a `pitch_m` cell every `step_m`, row by row to and fro, with a
    U-turn of 7 more points beyond each row's end (up to 2 steps out)."""
    n = max(1, round(pitch_m / step_m))
    out: list[Array] = []
    for j in range(n):
        xs = np.arange(n) * step_m
        if j % 2:
            xs = xs[::-1]
        if j:  # the U-turn from the last row's end
            sign = 1.0 if j % 2 else -1.0
            turn = np.cumsum(np.column_stack([sign * _U_VX, _U_VY]) * step_m, axis=0)
            out.append(out[-1][-1] + turn[:-1])  # its last point is this row's first
        out.append(np.column_stack([xs, np.full(n, j * step_m)]))
    return np.concatenate(out)


def sweep_path(pitch_m: float = 0.24, step_m: float = 0.02, heading_step_deg: float = 15.0,
               headings: int | None = None, turn_step_deg: float = 5.0) -> Array:
    """Offsets (K, 3) dx, dy, heading: `cell_walk` at every heading step (the first
    `headings` of them if given), as one path a robot could drive (2 cm a frame: 0.6 m/s at
    30 fps). At a walk's end the markers slow down, turn on the spot to the next heading
    (`turn_step_deg` a frame: 2.6 rad/s), come back and walk the cell back."""
    walk = cell_walk(pitch_m, step_m)
    count = round(360 / heading_step_deg) if headings is None else headings
    turns = max(1, round(heading_step_deg / turn_step_deg))
    out = []
    for k in range(count):
        w = walk if k % 2 == 0 else walk[::-1]
        th = np.radians(90.0 + k * heading_step_deg)
        out.append(np.column_stack([w, np.full(len(w), th)]))
        if k + 1 < count and len(w) > 1:
            end, v = w[-1], w[-1] - w[-2]
            nxt = th + np.radians(heading_step_deg)
            stop = [(*(end + a * v), th) for a in _STOP]
            spin = [(*(end + _STOP[-1] * v), th + np.radians(heading_step_deg) * i / turns)
                    for i in range(1, turns)]
            back = [(*(end + a * v), nxt) for a in _BACK]
            out.append(np.array(stop + spin + back))
    return np.concatenate(out)


class SweepScene:
    """A view drawn under one condition: `render(offset)` gives the frame of every marker at
    its grid point plus the offset (dx, dy, heading)."""

    def __init__(self, view: SweepView, condition: Condition, seed: int = 0,
                 supersample: int = 2) -> None:
        self.view = view
        self.condition = condition
        self.calib = view.calibration()
        self.fleet = view.fleet()
        self.ids = np.array([r.marker_id for r in self.fleet.robots])
        self.centres = view.centres()
        fx = CameraEffects(optics_blur_px=condition.blur_px, brightness_amp=condition.gain - 1,
                           brightness_period_s=GAIN_PERIOD_S)
        arena = load_arena(ARENA_FILE)
        self.camera = SyntheticCamera(self.calib, self.fleet, arena, effects=fx, seed=seed,
                                      supersample=supersample)
        ref = arena.reference_markers
        self.reference_ids = np.array([m.marker_id for m in ref], np.int64)
        at = np.array([[m.x, m.y, 0.0] for m in ref]).reshape(-1, 3)
        self.reference_px = self.calib.project(at) if len(ref) else np.zeros((0, 2))

    def poses(self, offset: Array) -> Array:
        """Every marker's pose (N, 3) at one offset (dx, dy, heading)."""
        n = len(self.centres)
        return np.column_stack([self.centres + offset[:2], np.full(n, offset[2])])

    def render(self, offset: Array) -> tuple[Array, FrameTruth]:
        """The frame (grey uint8) and its truth at one offset (dx, dy, heading)."""
        c = self.condition
        vel = np.tile([c.speed_mps, 0.0], (len(self.centres), 1)) if c.speed_mps else None
        return self.camera.render(self.poses(offset), GAIN_PERIOD_S / 4, vel,
                                  exposure_s=c.exposure_s)

    def score(self, ids: Array, corners: Array, truth: FrameTruth) -> tuple[Array, int, int]:
        """Which markers (N,) a set of detections (ids (M,), corners (M, 4, 2)) found; how many
        detections are misreads (on a marker, another id) and how many are false (an id where
        no marker is; a reference marker on the floor counts where it is)."""
        tc = truth.corners_px
        centre = tc.mean(axis=1)
        side = np.linalg.norm(tc - np.roll(tc, -1, axis=1), axis=2).mean(axis=1)
        found = np.zeros(len(self.ids), bool)
        misreads = false = 0
        for mid, c in zip(np.asarray(ids).ravel(), np.asarray(corners).reshape(-1, 4, 2),
                          strict=True):
            p = c.mean(axis=0)
            d = np.linalg.norm(centre - p, axis=1)
            k = int(np.argmin(d))
            if d[k] < 0.25 * side[k]:
                if self.ids[k] == mid:
                    found[k] = True
                else:
                    misreads += 1
                continue
            ref = np.flatnonzero(self.reference_ids == mid)
            if len(ref) and np.min(np.linalg.norm(self.reference_px[ref] - p, axis=1)) < 20:
                continue
            false += 1
        return found & truth.visible, misreads, false
