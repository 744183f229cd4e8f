"""Sub-pixel marker pose from the black square's edges, fitted on the marker's plane.

ArUco's corners come from 4 pixels each; the edges hold hundreds of pixels. Along each edge of
the detected square, short intensity profiles across the edge give sub-pixel edge points (the
area under the normalised step); they are undistorted, cast onto the plane z = height and a
square (centre, rotation, side) is fitted to them by Gauss-Newton. The centre and heading of
that square are the marker's pose.
"""

from __future__ import annotations

import cv2
import numpy as np

from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration, intersect_plane

SAMPLES_PER_EDGE = 10
PROFILE_POINTS = 9
OUTLIER_M = 0.003
# Local outward normals of the edges TL->TR (top), TR->BR (right), BR->BL (bottom), BL->TL.
_NORMALS = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])


_NEXT = np.array([1, 2, 3, 0])  # the corner each edge runs to
_T = np.linspace(0.2, 0.8, SAMPLES_PER_EDGE)  # where along an edge the profiles cross it
_S = np.linspace(-1.0, 1.0, PROFILE_POINTS)  # positions along a profile, in half-lengths
# Trapezoid-rule weights over _S: the area under a profile is one dot product.
_TRAPZ = np.full(PROFILE_POINTS, _S[1] - _S[0])
_TRAPZ[[0, -1]] *= 0.5
# The square's residuals are linear in z = (cos phi, sin phi, u, v, half) (see fit_squares):
# per edge, the coefficients of the point's (x, y) in the first two columns ...
# (x, y) @ _XY[k] = (N_k . p, N_k turned a quarter . p).
_XY = np.stack([_NORMALS, _NORMALS @ np.array([[0.0, 1.0], [-1.0, 0.0]])], -1)
# ... and the constant columns (u, v, half).
_CONST = np.array([[1.0, 0.0, -1.0], [0.0, -1.0, -1.0], [-1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])


MAX_ROW = 32000  # OpenCV's remap wants a map's sides under 32767


def sample_points(gray: Array, x: Array, y: Array, border: int = cv2.BORDER_REPLICATE
                  ) -> Array:
    """Bilinear samples of `gray` at points (x, y) of any shape, flat (remapped as one row, the
    fastest: remap pays per row; several rows only past MAX_ROW points)."""
    x = np.asarray(x, np.float32).ravel()
    y = np.asarray(y, np.float32).ravel()
    n = len(x)
    if n == 0:
        return np.zeros(0, gray.dtype)
    cols = min(n, MAX_ROW)
    rows = -(-n // cols)
    if rows * cols != n:
        x = np.pad(x, (0, rows * cols - n))
        y = np.pad(y, (0, rows * cols - n))
    out = cv2.remap(gray, x.reshape(rows, cols), y.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=border, borderValue=0)
    return out.ravel()[:n]


def edge_points(gray: Array, corners: Array) -> Array:
    """Sub-pixel points (M, 4, S, 2) on the 4 edges of each square given by `corners` (M, 4, 2)."""
    c = np.asarray(corners, float).reshape(-1, 4, 2)
    m = len(c)
    d = c[:, _NEXT] - c
    length = np.sqrt(np.einsum("mki,mki->mk", d, d))
    # outward normal for clockwise corners: the edge direction turned a quarter
    normal = np.stack([d[..., 1], -d[..., 0]], axis=-1) / np.maximum(length, 1e-9)[..., None]
    # profile half-length, inside one module (a sixth of the side)
    half = np.clip(length.mean(axis=1) * (0.7 / 6.0), 1.2, 4.0)  # (M,)
    base = c[:, :, None, :] + _T[None, None, :, None] * d[:, :, None, :]  # (M, 4, S, 2)
    step = normal * half[:, None, None]  # (M, 4, 2)
    # profile sample positions (M, 4, S, P), x and y apart (cheaper than one (..., 2) array)
    px = (base[..., 0, None] + _S * step[:, :, None, 0, None]).astype(np.float32)
    py = (base[..., 1, None] + _S * step[:, :, None, 1, None]).astype(np.float32)
    v = sample_points(gray, px, py).reshape(m, -1, PROFILE_POINTS).astype(np.float64)
    lo = v[..., :2].mean(axis=(1, 2))
    hi = v[..., -2:].mean(axis=(1, 2))
    vn = (v - lo[:, None, None]) / np.maximum(hi - lo, 1.0)[:, None, None]
    np.clip(vn, 0.0, 1.0, out=vn)
    # Step at e in [-1, 1]: integral of the normalised profile over [-1, 1] is 1 - e.
    e = (1.0 - vn @ _TRAPZ).reshape(m, 4, SAMPLES_PER_EDGE)  # half-lengths along the normal
    return base + (e * half[:, None, None])[..., None] * normal[:, :, None, :]


def fit_squares(
    world: Array, init: Array, sizes: Array, iterations: int = 3
) -> tuple[Array, Array]:
    """Fit squares (centre, rotation phi, side) to edge points on their planes (M, 4, S, 2).

    Returns poses (M, 3) with theta = phi + pi/2 (the printed top direction) and sides (M,).
    Points further off the current square than OUTLIER_M and than 3 times the mean
    residual (a corrupted profile) get no weight; the weights start from `init` and are
    renewed from each fit, `iterations` fits at most.

    Each fit is exact, not a Gauss-Newton step: a point p on edge k (outward normal n_k =
    R(phi) N_k) has the residual (p - centre) . n_k - half, which is linear in
    z = (cos phi, sin phi, u, v, half), u and v being the centre turned by phi. Least squares
    over (u, v, half) leaves a 2x2 problem in (cos phi, sin phi) on the unit circle: its
    eigenvector of the smallest eigenvalue (the sign that gives half > 0).
    """
    m = len(world)
    if m == 0:
        return np.zeros((0, 3)), np.zeros(0)
    pts = world.reshape(m, 4, -1, 2)
    ok = np.isfinite(pts).all(axis=-1)
    ref = np.asarray(init, float)[:, :2]  # points relative to the first guess: conditioning
    rel = np.where(ok[..., None], pts - ref[:, None, None, :], 0.0)
    k = rel.shape[2]
    a = np.empty((m, 4, k, 5))
    a[..., :2] = rel @ _XY[None]
    a[..., 2:] = _CONST[None, :, None, :]
    a = a.reshape(m, -1, 5)
    okf = ok.reshape(m, -1)
    phi0 = np.asarray(init, float)[:, 2] - np.pi / 2
    z = np.column_stack([np.cos(phi0), np.sin(phi0), np.zeros(m), np.zeros(m),
                         np.asarray(sizes, float) / 2])
    wgt = None
    for _ in range(max(1, iterations)):
        r = (a @ z[:, :, None])[..., 0]
        mean_abs = np.abs(np.where(okf, r, 0.0)).mean(axis=1)
        limit = np.maximum(OUTLIER_M, 3.0 * mean_abs)[:, None]
        new = okf & (np.abs(r) < limit)
        if wgt is not None and np.array_equal(new, wgt):
            break  # same weights: the same fit again
        wgt = new
        aw = a * wgt[..., None]
        mm = aw.transpose(0, 2, 1) @ a
        myy = mm[:, 2:, 2:] + 1e-12 * np.eye(3)
        g = np.linalg.solve(myy, mm[:, 2:, :2])  # (M, 3, 2): y = -g @ (c, s)
        red = mm[:, :2, :2] - mm[:, :2, 2:] @ g
        # smallest eigenvector of the symmetric 2x2 [[p, q], [q, s]]
        p_, q_, s_ = red[:, 0, 0], red[:, 0, 1], red[:, 1, 1]
        ang = 0.5 * np.arctan2(2.0 * q_, p_ - s_) + np.pi / 2
        cs = np.column_stack([np.cos(ang), np.sin(ang)])
        y = -(g @ cs[:, :, None])[..., 0]
        flip = y[:, 2] < 0
        cs[flip] *= -1
        y[flip] *= -1
        z = np.column_stack([cs, y])
    c, s, u, v, half = z.T
    x = ref[:, 0] + s * u + c * v
    yy = ref[:, 1] - c * u + s * v
    phi = np.arctan2(s, c)
    theta = np.arctan2(np.cos(phi), -np.sin(phi))
    return np.column_stack([x, yy, theta]), 2.0 * half


def refine_poses(
    gray: Array,
    calib: CameraCalibration,
    corners: Array,
    init: Array,
    sizes: Array,
    heights: Array,
) -> tuple[Array, Array]:
    """Refined poses (M, 3) and fitted sides (M,) of markers with detected corners (M, 4, 2)."""
    if len(corners) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    return fit_on_planes(calib, edge_points(gray, corners), init, sizes, heights)


def fit_on_planes(calib: CameraCalibration, img_pts: Array, init: Array, sizes: Array,
                  heights: Array) -> tuple[Array, Array]:
    """Poses (M, 3) and sides (M,) of the squares fitted to edge points (M, 4, S, 2) in the
    image, undistorted and cast onto the planes z = heights."""
    m = len(img_pts)
    if m == 0:
        return np.zeros((0, 3)), np.zeros(0)
    h = np.repeat(np.asarray(heights, float), img_pts[0].size // 2)
    world = intersect_plane(calib, img_pts.reshape(-1, 2), h)[:, :2].reshape(m, 4, -1, 2)
    return fit_squares(world, init, sizes)
