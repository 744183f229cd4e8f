"""A second reading of the squares ArUco found but could not read: sub-pixel edges, then the
cell centres sampled between them.

At about 3 px a module (an 8 cm marker on the dry run's camera) OpenCV decodes a candidate from
its contour's corners (off by up to a pixel) and nearest-pixel samples of the warped square;
blur and the sampling phase then flip bits and the marker is "rejected" although its square was
found. Here each candidate's edges are measured (`refine.edge_points`, lines fitted to them:
`verify.line_corners`), the 6x6 cells and the white quiet zone around them are sampled at their
centres with bilinear interpolation, thresholded halfway between the border's black and the
quiet zone's white, and the 16 data bits must match a dictionary pattern exactly, in one of its
4 turns, with every data cell clearly on its side of the threshold.
"""

from __future__ import annotations

import numpy as np

from nxtform.geometry import Array
from nxtform.vision.markers import MODULES, marker_image
from nxtform.vision.refine import edge_points, sample_points
from nxtform.vision.verify import line_corners, square_to_quads

MIN_CONTRAST = 40.0  # grey levels between the border's black and the quiet zone's white
MAX_BORDER_ERRORS = 1  # border cells read white
MAX_QUIET_ERRORS = 3  # quiet-zone cells read black (of 28): darker than QUIET_FLOOR of the
QUIET_FLOOR = 0.3  # way from the border's black to the quiet zone's white
MIN_MARGIN = 0.1  # every data cell this fraction of the contrast away from the threshold
DICTIONARY_SIZE = 100
REFIT = 0.05  # edges measured again after a first fit that moved a corner this much (of a side)
MAX_MOVE = 0.25  # a fit that moves a corner further (of a side) is not believed
MIN_SIDE_RATIO = 0.5  # a marker's shortest side is at least this much of its longest


def _grid() -> tuple[Array, Array, Array, Array]:
    """Sample points of the 8x8 cells (the 6x6 marker and its quiet-zone ring) on the unit
    square (64, 2), row-major from the top-left; masks of the border, data and quiet cells."""
    idx = np.arange(-1, MODULES + 1)
    r, c = np.meshgrid(idx, idx, indexing="ij")
    pts = np.column_stack([(c.ravel() + 0.5) / MODULES, (r.ravel() + 0.5) / MODULES])
    r, c = r.ravel(), c.ravel()
    quiet = (r < 0) | (r >= MODULES) | (c < 0) | (c >= MODULES)
    border = ~quiet & ((r == 0) | (r == MODULES - 1) | (c == 0) | (c == MODULES - 1))
    data = ~quiet & ~border
    return pts, np.flatnonzero(border), np.flatnonzero(data), np.flatnonzero(quiet)


_PTS, _BORDER, _DATA, _QUIET = _grid()
_WEIGHTS = 1 << np.arange(16)  # data bits, row-major, to an int


def _dictionary_codes() -> Array:
    """The dictionary's data bits as ints (4, D): row k is every id seen turned by k quarters
    (np.rot90), so a candidate read with k = 1 has its top-left corner at its second corner."""
    inner = [marker_image(i, 1, 0)[1:-1, 1:-1] > 127 for i in range(DICTIONARY_SIZE)]
    return np.array([[int(np.rot90(b, -k).ravel() @ _WEIGHTS) for b in inner] for k in range(4)])


_CODES = _dictionary_codes()  # at import (8 ms): not in the first frame's time


_NEXT = np.array([1, 2, 3, 0])  # the corner after each one
_UNIT_H = np.column_stack([_PTS, np.ones(len(_PTS))]).T  # (3, 64) homogeneous sample points


def clockwise(quads: Array) -> Array:
    """The quadrilaterals (M, 4, 2) with their corners turned clockwise on the image (y down),
    the order of ArUco's corners and of `edge_points`."""
    q = np.asarray(quads, float).reshape(-1, 4, 2)
    n = q[:, _NEXT]
    area = np.sum(q[..., 0] * n[..., 1] - n[..., 0] * q[..., 1], axis=1)
    return np.where((area < 0)[:, None, None], q[:, ::-1], q)


def sides(quads: Array) -> Array:
    """Mean side length (M,) of quadrilaterals (M, 4, 2)."""
    d = quads[:, _NEXT] - quads
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2).mean(axis=1)


def refined_quads(gray: Array, quads: Array) -> Array:
    """Corners (M, 4, 2) where lines fitted to each quadrilateral's measured edges meet, the
    edges measured again where the first fit moved a corner by more than REFIT of a side (a
    contour's corners are cut off on a marker turned 45 degrees); the given corners where the
    fit fails or moves a corner further than MAX_MOVE of a side."""
    if len(quads) == 0:
        return quads
    side = sides(quads)[:, None]
    found = line_corners(edge_points(gray, quads))
    again = np.flatnonzero(_moved(found, quads).max(axis=1) > REFIT * side[:, 0])
    if len(again):
        found[again] = line_corners(edge_points(gray, found[again]))
    moved = _moved(found, quads)
    ok = np.all(np.isfinite(moved) & (moved < MAX_MOVE * side), axis=1)
    return np.where(ok[:, None, None], found, quads)


def _moved(a: Array, b: Array) -> Array:
    """Distances (M, 4) between the corners of two sets of quadrilaterals."""
    d = a - b
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)


def _sample(gray: Array, quads: Array) -> Array:
    """Grey values (M, 64) at the centres of the 8x8 cells of each quadrilateral (M, 4, 2)."""
    uv = square_to_quads(quads, _UNIT_H)
    return sample_points(gray, uv[..., 0], uv[..., 1]).reshape(len(quads), -1).astype(float)


def _framed(v: Array, slack: int = 0) -> tuple[Array, Array, Array]:
    """Whether cell samples (M, 64) show a black border in a white quiet zone with enough
    contrast (`slack` more wrong cells allowed, for corners not refined yet); the threshold
    halfway between them (M, 1) and the contrast (M,)."""
    border = v[:, _BORDER]
    ring = np.sort(v[:, _QUIET], axis=1)
    dark = border.mean(axis=1)
    bright = 0.5 * (ring[:, 13] + ring[:, 14])  # the median: a few blurred cells do not count
    thr = 0.5 * (bright + dark)[:, None]
    contrast = bright - dark
    grey = (dark + QUIET_FLOOR * contrast)[:, None]  # motion smears a 1-module quiet zone
    ok = ((contrast >= MIN_CONTRAST)
          & (np.count_nonzero(border > thr, axis=1) <= MAX_BORDER_ERRORS + slack)
          & (np.count_nonzero(ring <= grey, axis=1) <= MAX_QUIET_ERRORS + slack))
    return ok, thr, contrast


def plausible(quads: Array) -> Array:
    """Whether quadrilaterals (M, 4, 2) that ArUco read are about square (M,): the shortest
    side at least half the longest. ArUco reads the odd sliver along a robot's plate as a
    marker; its border bits it has checked itself."""
    q = np.asarray(quads, float).reshape(-1, 4, 2)
    d = q[:, _NEXT] - q
    side = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
    return side.min(axis=1) >= MIN_SIDE_RATIO * side.max(axis=1)


def first_look(gray: Array, quads: Array, min_side_px: float = 8.0) -> tuple[Array, Array]:
    """The quadrilaterals (M, 4, 2) turned clockwise, and the indices of those a cheap look
    at their unrefined cells finds framed: a black border in a white quiet zone, with slack
    (most candidates are not: clutter, the markers' own inner shapes)."""
    q = clockwise(quads)
    if len(q) == 0:
        return q, np.zeros(0, int)
    framed, _, _ = _framed(_sample(gray, q), slack=4)
    # (No look at the data bits: every 16-bit pattern is within 3 bits of some code, and
    # markers ArUco rejected come up 3 bits off unrefined.)
    return q, np.flatnonzero((sides(q) >= min_side_px) & framed)


def read_looked(gray: Array, quads: Array) -> tuple[Array, Array]:
    """The id each clockwise quadrilateral (M, 4, 2) shows (-1: none), read on its refined
    edges, and its corners in ArUco order (top-left of the printed marker first)."""
    ids = np.full(len(quads), -1, np.int64)
    if len(quads) == 0:
        return ids, quads
    r = refined_quads(gray, quads)
    v = _sample(gray, r)
    ok, thr, contrast = _framed(v)
    data = v[:, _DATA]
    ok &= (np.abs(data - thr) >= MIN_MARGIN * contrast[:, None]).all(axis=1)
    code = (data > thr) @ _WEIGHTS
    out = quads.copy()
    for j in np.flatnonzero(ok):
        turn, mid = np.nonzero(code[j] == _CODES)
        if len(mid):
            ids[j] = mid[0]
            out[j] = r[j][(np.arange(4) + turn[0]) % 4]
    return ids, out


def read_quads(gray: Array, quads: Array, min_side_px: float = 8.0) -> tuple[Array, Array]:
    """The id each quadrilateral (M, 4, 2) shows (-1: none) and its corners in ArUco order
    (top-left of the printed marker first), refined on its edges: `first_look`, then
    `read_looked` for those it passes."""
    q, keep = first_look(gray, quads, min_side_px)
    ids = np.full(len(q), -1, np.int64)
    if len(keep):
        ids[keep], q[keep] = read_looked(gray, q[keep])
    return ids, q
