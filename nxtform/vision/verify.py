"""Follow a marker from its predicted pose without a new detection, and check its identity.

Between whole-frame detections a robot seen in the last frame is measured directly: its
predicted square is projected, the edge fit of `refine.py` is run from there (twice), and the
marker's 6x6 cells plus its white quiet zone are sampled at the fitted pose and compared with
the printed pattern of its id. Only a pattern that matches (up to one data bit) counts; anything
else falls back to ArUco detection in a window.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.markers import MODULES, marker_corners_local, marker_image
from nxtform.vision.refine import refine_poses

MIN_CONTRAST = 40.0
MAX_DATA_ERRORS = 1
MAX_BORDER_ERRORS = 1
MAX_QUIET_ERRORS = 3
REFIT_FRACTION = 0.01  # of the marker side: 0.5 mm for 5 cm


@lru_cache(maxsize=256)
def _pattern(marker_id: int) -> Array:
    """The printed 6x6 cells of a marker, True = white."""
    return marker_image(marker_id, 1, 0) > 127


def _layout() -> tuple[Array, Array, Array]:
    """Local centres, for a marker of side 1, of the 6x6 cells (36, 2) and of the quiet-zone
    ring (28, 2), and the border mask (36,); row-major, row 0 at the printed top."""
    m = 1.0 / MODULES
    rc = np.arange(MODULES)
    r, c = np.meshgrid(rc, rc, indexing="ij")
    cells = np.column_stack([(c.ravel() - 2.5) * m, (2.5 - r.ravel()) * m])
    border = (r.ravel() == 0) | (r.ravel() == 5) | (c.ravel() == 0) | (c.ravel() == 5)
    ring = np.arange(-1, MODULES + 1)
    rr, cc = np.meshgrid(ring, ring, indexing="ij")
    edge = (rr == -1) | (rr == MODULES) | (cc == -1) | (cc == MODULES)
    quiet = np.column_stack([(cc[edge] - 2.5) * m, (2.5 - rr[edge]) * m])
    return cells, quiet, border


_CELLS, _QUIET, _BORDER = _layout()
_UNIT_CORNERS = marker_corners_local(1.0)


def _to_world(local: Array, poses: Array, sizes: Array, heights: Array) -> Array:
    """Marker-local points (K, 2) of unit markers (+y = printed top) to world points
    (M, K, 3) for markers at poses (M, 3) of the given sides, on their planes."""
    a = poses[:, 2] - np.pi / 2
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    lx, ly = local[None, :, 0] * sizes[:, None], local[None, :, 1] * sizes[:, None]
    x = poses[:, 0:1] + c * lx - s * ly
    y = poses[:, 1:2] + s * lx + c * ly
    return np.stack([x, y, np.broadcast_to(heights[:, None], x.shape)], axis=-1)


def project_squares(calib: CameraCalibration, poses: Array, sizes: Array, heights: Array
                    ) -> Array:
    """Image corners (M, 4, 2) in ArUco order of markers at `poses` on their planes."""
    w = _to_world(_UNIT_CORNERS, poses, np.asarray(sizes, float), np.asarray(heights, float))
    return calib.project(w.reshape(-1, 3)).reshape(-1, 4, 2)


def verify(gray: Array, calib: CameraCalibration, poses: Array, ids: Array, sizes: Array,
           heights: Array) -> Array:
    """For each marker pose, whether the image shows that id's pattern there (M,) bool."""
    m = len(poses)
    if m == 0:
        return np.zeros(0, bool)
    local = np.concatenate([_CELLS, _QUIET])
    w = _to_world(local, poses, np.asarray(sizes, float), np.asarray(heights, float))
    uv = calib.project(w.reshape(-1, 3)).astype(np.float32).reshape(1, -1, 2)
    vals = cv2.remap(gray, uv, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0).reshape(m, -1).astype(float)
    cells, quiet = vals[:, :36], vals[:, 36:]
    pattern = np.stack([_pattern(int(i)).ravel() for i in ids])  # (M, 36) True = white
    dark = cells[:, _BORDER].mean(axis=1)
    bright = quiet.mean(axis=1)
    thr = 0.5 * (bright + dark)[:, None]
    white = cells > thr
    data = ~_BORDER
    return (
        (bright - dark >= MIN_CONTRAST)
        & (np.count_nonzero(white[:, _BORDER], axis=1) <= MAX_BORDER_ERRORS)
        & (np.count_nonzero(white[:, data] != pattern[:, data], axis=1) <= MAX_DATA_ERRORS)
        & (np.count_nonzero(quiet <= thr, axis=1) <= MAX_QUIET_ERRORS)
    )


def follow(gray: Array, calib: CameraCalibration, predicted: Array, ids: Array, sizes: Array,
           heights: Array) -> tuple[Array, Array, Array]:
    """Measure markers near their predicted poses: (poses (M, 3), sides (M,), verified (M,))."""
    corners = project_squares(calib, predicted, sizes, heights)
    poses, sides = refine_poses(gray, calib, corners, predicted, sizes, heights)
    # The edge profiles are centred on the predicted edges; where the prediction was off by
    # more than a fraction of a module, fit again from the first fit.
    moved = np.linalg.norm(poses[:, :2] - predicted[:, :2], axis=1) > REFIT_FRACTION * sizes
    if np.any(moved):
        again = project_squares(calib, poses[moved], sizes[moved], heights[moved])
        poses[moved], sides[moved] = refine_poses(gray, calib, again, poses[moved],
                                                  sizes[moved], heights[moved])
    finite = np.all(np.isfinite(poses), axis=1)
    poses = np.where(finite[:, None], poses, predicted)
    ok = finite & verify(gray, calib, poses, ids, sizes, heights)
    near = np.linalg.norm(poses[:, :2] - predicted[:, :2], axis=1) < 0.5 * sizes
    return poses, sides, ok & near
