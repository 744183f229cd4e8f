"""Cameras in a row over a longer floor, each on the same floor frame: the dry run's set-up of a
floor too long for one camera (`hw_mock` draws each; camera agents track each), and each
camera's pose fitted to the shared reference markers, with the check that neighbours agree.

Each camera is the dry run's default one (`calibration.default_camera`: 1280x720, f = 650 px,
2.9 m up, which sees about 5.7 x 3.2 m), its centre at the middle of its share of the floor's
length, so neighbours overlap by the view's length less the share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig, ReferenceMarker
from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration, default_camera, intersect_plane
from nxtform.vision.floor import FloorResult, fit_floor_pose


def row_of_cameras(arena: ArenaConfig, n: int = 2) -> list[CameraCalibration]:
    """`n` default cameras over `arena`, along x, each over the centre of its 1/n of it."""
    share = (arena.x_max - arena.x_min) / n
    cy = (arena.y_min + arena.y_max) / 2
    return [default_camera(arena_centre=(arena.x_min + (k + 0.5) * share, cy))
            for k in range(n)]


def footprint(calib: CameraCalibration, height_m: float = 0.0, margin_px: float = 0.0
              ) -> Array:
    """The floor box x0, y0, x1, y1 (m) inside the image's corners, `margin_px` in, at plane
    z = `height_m` (the inner box of the four corners' points on that plane)."""
    w, h = calib.image_size
    m = margin_px
    px = np.array([[m, m], [w - 1 - m, m], [w - 1 - m, h - 1 - m], [m, h - 1 - m]], float)
    pts = intersect_plane(calib, px, height_m)
    xs, ys = np.sort(pts[:, 0]), np.sort(pts[:, 1])
    return np.array([xs[1], ys[1], xs[2], ys[2]])  # the inner box of the four corners


def edge_markers(arena: ArenaConfig, spacing_m: float = 1.0, first_id: int = 40,
                 size_m: float = 0.12, inset_m: float = 0.3) -> tuple[ReferenceMarker, ...]:
    """Reference markers along both long edges of `arena`, about `spacing_m` apart, ends
    included: every camera of a row sees some, and neighbours share those of their overlap."""
    n = max(2, round((arena.x_max - arena.x_min - 2 * inset_m) / spacing_m) + 1)
    xs = np.linspace(arena.x_min + inset_m, arena.x_max - inset_m, n)
    ys = (arena.y_min + inset_m, arena.y_max - inset_m)
    return tuple(ReferenceMarker(first_id + 2 * i + j, float(x), float(y), size_m)
                 for i, x in enumerate(xs) for j, y in enumerate(ys))


@dataclass
class FloorOfCameras:
    """Each camera's pose fitted to the reference markers it sees, and how well neighbours
    agree on the markers both see: the same floor frame, or not."""

    fits: dict[str, FloorResult]
    # marker id -> the largest distance (mm) between its centre as any two cameras put it
    shared_mm: dict[int, float]

    def report(self) -> str:
        lines = []
        for name, fit in self.fits.items():
            worst = max(fit.residual_mm.values())
            lines.append(f"camera {name}: markers {', '.join(map(str, fit.markers_used))}, "
                         f"rms {fit.rms_px:.3f} px, worst marker {worst:.2f} mm")
        if self.shared_mm:
            lines.append("seen by several cameras: " + ", ".join(
                f"{k} {v:.2f} mm apart" for k, v in sorted(self.shared_mm.items())))
        else:
            lines.append("no reference marker is seen by two cameras: their agreement is "
                         "not checked (put markers in each overlap)")
        return "\n".join(lines)


def fit_floor_of_cameras(intrinsics: dict[str, CameraCalibration], arena: ArenaConfig,
                         corners: dict[str, dict[int, Array]]) -> FloorOfCameras:
    """`floor.fit_floor_pose` for each camera (its corners of the reference markers), then
    where each camera puts every marker two or more of them see (floor plane, centre)."""
    refs = {m.marker_id for m in arena.reference_markers}
    fits = {name: fit_floor_pose(intrinsics[name], arena, corners[name]) for name in intrinsics}
    placed: dict[int, list[Array]] = {}
    for name, fit in fits.items():
        calib = intrinsics[name].with_pose(fit.rvec, fit.tvec)
        for mid in fit.markers_used:
            if mid in refs:
                xy = intersect_plane(calib, corners[name][mid], 0.0)[:, :2].mean(axis=0)
                placed.setdefault(mid, []).append(xy)
    shared = {mid: 1000 * max(float(np.linalg.norm(a - b)) for a in pts for b in pts)
              for mid, pts in placed.items() if len(pts) > 1}
    return FloorOfCameras(fits, shared)
