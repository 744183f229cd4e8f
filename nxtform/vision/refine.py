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


def edge_points(gray: Array, corners: Array) -> Array:
    """Sub-pixel points (M, 4, S, 2) on the 4 edges of each square given by `corners` (M, 4, 2)."""
    c = corners.reshape(-1, 4, 2)
    m = len(c)
    a, b = c, np.roll(c, -1, axis=1)
    d = b - a
    length = np.linalg.norm(d, axis=2, keepdims=True)
    u = d / np.maximum(length, 1e-9)
    normal = np.stack([u[..., 1], -u[..., 0]], axis=-1)  # outward for clockwise corners
    module = length.mean(axis=1, keepdims=True) / 6.0  # (M, 1, 1)
    half = np.clip(0.7 * module, 1.2, 4.0)  # profile half-length, inside one module
    t = np.linspace(0.2, 0.8, SAMPLES_PER_EDGE)
    base = a[:, :, None, :] + t[None, None, :, None] * d[:, :, None, :]  # (M, 4, S, 2)
    s = np.linspace(-1.0, 1.0, PROFILE_POINTS)  # (P,)
    offs = s[None, None, None, :, None] * half[:, :, :, None, None] * normal[:, :, None, None, :]
    pts = base[:, :, :, None, :] + offs  # (M, 4, S, P, 2)
    flat = pts.reshape(1, -1, 2).astype(np.float32)
    vals = cv2.remap(gray, flat, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    v = vals.reshape(m, 4, SAMPLES_PER_EDGE, PROFILE_POINTS).astype(np.float64)
    lo = v[..., :2].reshape(m, -1).mean(axis=1)[:, None, None, None]
    hi = v[..., -2:].reshape(m, -1).mean(axis=1)[:, None, None, None]
    vn = np.clip((v - lo) / np.maximum(hi - lo, 1.0), 0.0, 1.0)
    # Step at e in [-1, 1]: integral of the normalised profile over [-1, 1] is 1 - e.
    area = np.trapezoid(vn, s, axis=-1)
    e = (1.0 - area) * half[..., 0][:, :, None]  # pixels along the outward normal
    return base + e[..., None] * normal[:, :, None, :]


def fit_squares(
    world: Array, init: Array, sizes: Array, iterations: int = 3
) -> tuple[Array, Array]:
    """Fit squares (centre, rotation phi, side) to edge points on their planes (M, 4, S, 2).

    Returns poses (M, 3) with theta = phi + pi/2 (the printed top direction) and sides (M,).
    Points further off the current square than OUTLIER_M and than 3 times the mean
    residual (a corrupted profile) get no weight.
    """
    m = len(world)
    pts = world.reshape(m, 4, -1, 2)
    ok = np.all(np.isfinite(pts), axis=-1)
    pts = np.where(ok[..., None], pts, 0.0)
    x, y, phi = init[:, 0].copy(), init[:, 1].copy(), init[:, 2] - np.pi / 2
    half = np.asarray(sizes, float) / 2
    ones = -np.ones(ok.shape)
    for _ in range(iterations):
        c, s = np.cos(phi), np.sin(phi)
        # world normals of the 4 edges (M, 4, 2): R(phi) applied to the local normals
        n = np.stack([c[:, None] * _NORMALS[:, 0] - s[:, None] * _NORMALS[:, 1],
                      s[:, None] * _NORMALS[:, 0] + c[:, None] * _NORMALS[:, 1]], -1)
        rel = pts - np.stack([x, y], -1)[:, None, None, :]
        r = (rel * n[:, :, None, :]).sum(-1) - half[:, None, None]
        dr = rel[..., 1] * n[:, :, None, 0] - rel[..., 0] * n[:, :, None, 1]  # d r / d phi
        jac = np.stack([np.broadcast_to(-n[:, :, None, 0], r.shape),
                        np.broadcast_to(-n[:, :, None, 1], r.shape), dr, ones], -1)
        mean_abs = np.abs(np.where(ok, r, 0.0)).reshape(m, -1).mean(axis=1)
        limit = np.maximum(OUTLIER_M, 3.0 * mean_abs)[:, None, None]
        wgt = (ok & (np.abs(r) < limit)).astype(float)
        j = jac.reshape(m, -1, 4)
        jw = (j * wgt.reshape(m, -1, 1)).transpose(0, 2, 1)
        a = jw @ j + 1e-12 * np.eye(4)
        b = -(jw @ r.reshape(m, -1, 1))
        step = np.linalg.solve(a, b)[..., 0]
        x, y, phi, half = x + step[:, 0], y + step[:, 1], phi + step[:, 2], half + step[:, 3]
    theta = np.arctan2(np.cos(phi), -np.sin(phi))
    return np.column_stack([x, y, theta]), 2.0 * half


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
    img_pts = edge_points(gray, corners)
    m = len(corners)
    h = np.repeat(np.asarray(heights, float), img_pts[0].size // 2)
    world = intersect_plane(calib, img_pts.reshape(-1, 2), h)[:, :2].reshape(m, 4, -1, 2)
    return fit_squares(world, init, sizes)
