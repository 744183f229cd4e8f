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
from nxtform.vision.refine import edge_points, fit_on_planes, sample_points

MIN_CONTRAST = 40.0
MAX_DATA_ERRORS = 1
MAX_BORDER_ERRORS = 1
MAX_QUIET_ERRORS = 3
# Fit again a marker whose first fit moved more than this fraction of its side from the
# prediction (0.25 mm for 5 cm). Measured on tools/bench_tracker.py: 0.01 gave a position p95 of
# 0.067 mm, 0.005 gives 0.057 mm (heading 0.073 -> 0.069 deg) for about 0.1 ms a frame more;
# 0 (always) gains nothing more there and costs 0.4 ms a frame on the dry run's view.
REFIT_FRACTION = 0.005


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


@lru_cache(maxsize=64)
def _data_patterns(ids: tuple[int, ...]) -> Array:
    """The printed data cells (M, 16) of markers `ids`, True = white."""
    return np.stack([_pattern(i).ravel()[_DATA] for i in ids])


_LOCAL = np.concatenate([_CELLS, _QUIET])  # where verify() samples, unit marker
_DATA = np.flatnonzero(~_BORDER)
_BORDER_I = np.flatnonzero(_BORDER)


def square_to_quads(quads: Array, pts_h: Array) -> Array:
    """Points (3, P) (homogeneous) of the unit square mapped into each quadrilateral
    (M, 4, 2) by the homography that takes (0,0), (1,0), (1,1), (0,1) to its corners:
    (M, P, 2)."""
    x, y = quads[..., 0], quads[..., 1]
    dx1, dx2, dx3 = x[:, 1] - x[:, 2], x[:, 3] - x[:, 2], x[:, 0] - x[:, 1] + x[:, 2] - x[:, 3]
    dy1, dy2, dy3 = y[:, 1] - y[:, 2], y[:, 3] - y[:, 2], y[:, 0] - y[:, 1] + y[:, 2] - y[:, 3]
    den = dx1 * dy2 - dx2 * dy1
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (dx3 * dy2 - dx2 * dy3) / den
        h = (dx1 * dy3 - dx3 * dy1) / den
    hom = np.empty((len(quads), 3, 3))
    hom[:, 0] = np.column_stack([x[:, 1] - x[:, 0] + g * x[:, 1],
                                 x[:, 3] - x[:, 0] + h * x[:, 3], x[:, 0]])
    hom[:, 1] = np.column_stack([y[:, 1] - y[:, 0] + g * y[:, 1],
                                 y[:, 3] - y[:, 0] + h * y[:, 3], y[:, 0]])
    hom[:, 2] = np.column_stack([g, h, np.ones(len(quads))])
    p = hom @ pts_h  # (M, 3, P)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (p[:, :2] / p[:, 2:]).transpose(0, 2, 1)


# verify()'s sample points on the unit square (0, 0) top-left .. (1, 1) bottom-right,
# homogeneous (3, 64)
_LOCAL_H = np.vstack([_LOCAL[:, 0] + 0.5, 0.5 - _LOCAL[:, 1], np.ones(len(_LOCAL))])


def verify(gray: Array, calib: CameraCalibration, poses: Array, ids: Array, sizes: Array,
           heights: Array) -> Array:
    """For each marker pose, whether the image shows that id's pattern there (M,) bool.

    The cells are sampled through the homography of the marker's four projected corners (the
    lens's distortion bends a marker's cells by at most 0.02 px): 4 points projected a marker,
    not 64."""
    m = len(poses)
    if m == 0:
        return np.zeros(0, bool)
    corners = project_squares(calib, poses, sizes, heights)
    uv = square_to_quads(corners, _LOCAL_H)
    vals = sample_points(gray, uv[..., 0], uv[..., 1], cv2.BORDER_CONSTANT).reshape(m, -1)
    vals = vals.astype(float)
    cells, quiet = vals[:, :36], vals[:, 36:]
    pattern = _data_patterns(tuple(int(i) for i in ids))  # (M, 16) True = white
    border = cells[:, _BORDER_I]
    dark = border.mean(axis=1)
    bright = quiet.mean(axis=1)
    thr = 0.5 * (bright + dark)[:, None]
    return (
        (bright - dark >= MIN_CONTRAST)
        & (np.count_nonzero(border > thr, axis=1) <= MAX_BORDER_ERRORS)
        & (np.count_nonzero((cells[:, _DATA] > thr) != pattern, axis=1) <= MAX_DATA_ERRORS)
        & (np.count_nonzero(quiet <= thr, axis=1) <= MAX_QUIET_ERRORS)
    )


def line_corners(pts: Array) -> Array:
    """Corners (M, 4, 2) of the quadrilaterals whose edges pass through edge points
    (M, 4, S, 2): a line fitted to each edge (total least squares), adjacent lines intersected
    (NaN where two are parallel)."""
    c = pts.mean(axis=2)  # a point of each edge line (M, 4, 2)
    d = pts - c[:, :, None, :]
    sxx = np.einsum("mks,mks->mk", d[..., 0], d[..., 0])
    syy = np.einsum("mks,mks->mk", d[..., 1], d[..., 1])
    sxy = np.einsum("mks,mks->mk", d[..., 0], d[..., 1])
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # principal direction
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (M, 4, 2)
    # corner k starts edge k and ends edge k - 1: c[k-1] + t u[k-1] = c[k] + s u[k]
    cp, up = c[:, _PREV], u[:, _PREV]
    cross = up[..., 0] * u[..., 1] - up[..., 1] * u[..., 0]
    dc = c - cp
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (dc[..., 0] * u[..., 1] - dc[..., 1] * u[..., 0]) / cross
    return cp + t[..., None] * up


_PREV = np.array([3, 0, 1, 2])  # the edge that ends at each corner


def follow(gray: Array, calib: CameraCalibration, predicted: Array, ids: Array, sizes: Array,
           heights: Array) -> tuple[Array, Array, Array]:
    """Measure markers near their predicted poses: (poses (M, 3), sides (M,), verified (M,)).

    Edge points are found across the predicted square's edges. A step off a profile's centre
    is measured with a small bias, so where the edges they show lie further than
    REFIT_FRACTION of the side from the predicted ones (lines fitted to them, in the image),
    the profiles are taken again, centred there. The square is then fitted on its plane.
    """
    corners = project_squares(calib, predicted, sizes, heights)
    pts = edge_points(gray, corners)
    found = line_corners(pts)
    side_px = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2).mean(axis=1)
    shift = np.linalg.norm((found - corners).mean(axis=1), axis=1)  # of the centre
    moved = np.isfinite(shift) & (shift > REFIT_FRACTION * side_px)
    if np.any(moved):
        pts[moved] = edge_points(gray, found[moved])
    poses, sides = fit_on_planes(calib, pts, predicted, sizes, heights)
    finite = np.all(np.isfinite(poses), axis=1)
    poses = np.where(finite[:, None], poses, predicted)
    ok = finite & verify(gray, calib, poses, ids, sizes, heights)
    near = np.linalg.norm(poses[:, :2] - predicted[:, :2], axis=1) < 0.5 * sizes
    return poses, sides, ok & near
