"""Cameras in a row over a longer floor, each on the same floor frame: the dry run's set-up of a
floor too long for one camera (`hw_mock` draws each; camera agents track each).

Each camera is the dry run's default one (`calibration.default_camera`: 1280x720, f = 650 px,
2.9 m up, which sees about 5.7 x 3.2 m), its centre at the middle of its share of the floor's
length, so neighbours overlap by the view's length less the share.
"""

from __future__ import annotations

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration, default_camera, intersect_plane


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
