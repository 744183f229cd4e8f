"""Camera intrinsics from ChArUco board views (OpenCV 5: CharucoDetector, matchImagePoints,
calibrateCamera), with a report of reprojection error and of how much of the image was covered.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from nxtform.geometry import Array
from nxtform.vision.aruco import to_gray
from nxtform.vision.markers import charuco_board

COVERAGE_GRID = (8, 6)  # image cells (columns, rows) for the coverage figure
MIN_CORNERS = 12


@dataclass
class BoardView:
    """The board corners found in one image: object points (K, 3) and image points (K, 2)."""

    obj: Array
    img: Array
    index: int


@dataclass
class IntrinsicsResult:
    """Result of an intrinsics fit."""

    camera_matrix: Array
    dist_coeffs: Array
    rms_px: float
    per_view_rms_px: Array
    coverage: float  # fraction of the COVERAGE_GRID cells holding at least one corner
    views: int
    corners: int
    image_size: tuple[int, int]

    def report(self) -> str:
        """A few lines for the terminal."""
        k, d = self.camera_matrix, self.dist_coeffs
        lines = [
            f"views used: {self.views}, corners: {self.corners}",
            f"rms reprojection error: {self.rms_px:.3f} px (worst view "
            f"{self.per_view_rms_px.max():.3f} px)",
            f"fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f}",
            "dist k1 k2 p1 p2 k3: " + " ".join(f"{v:+.5f}" for v in d),
            f"image coverage: {100 * self.coverage:.0f} % of {COVERAGE_GRID[0]}x"
            f"{COVERAGE_GRID[1]} cells",
        ]
        if self.coverage < 0.8:
            lines.append("warning: views do not cover the image; k3 and the corners will be off."
                         " Show the board near every edge and corner of the image.")
        return "\n".join(lines)


class BoardDetector:
    """Finds ChArUco corners of the project's board in images."""

    def __init__(self, board: cv2.aruco.CharucoBoard | None = None) -> None:
        self.board = board or charuco_board()
        # OpenCV's defaults: the board's markers are big, and its own corner refinement is
        # measured better here than with the small-marker tuning (fx 0.1 % vs 0.5 % off).
        params = cv2.aruco.DetectorParameters()
        self.detector = cv2.aruco.CharucoDetector(
            self.board, cv2.aruco.CharucoParameters(), params
        )

    def find(self, image: Array, index: int = 0) -> BoardView | None:
        """The board's corners in `image`, or None when fewer than MIN_CORNERS are seen."""
        gray = to_gray(image)
        corners, ids, _, _ = self.detector.detectBoard(gray)
        if ids is None or len(ids) < MIN_CORNERS:
            return None
        obj, img = self.board.matchImagePoints(corners, ids)
        if obj is None or len(obj) < MIN_CORNERS:
            return None
        return BoardView(obj.reshape(-1, 3).astype(np.float32),
                         img.reshape(-1, 2).astype(np.float32), index)


def coverage(views: Iterable[BoardView], image_size: tuple[int, int]) -> float:
    """Fraction of image cells (COVERAGE_GRID) in which at least one corner was seen."""
    w, h = image_size
    gx, gy = COVERAGE_GRID
    hit = np.zeros((gy, gx), bool)
    for v in views:
        cx = np.clip((v.img[:, 0] / w * gx).astype(int), 0, gx - 1)
        cy = np.clip((v.img[:, 1] / h * gy).astype(int), 0, gy - 1)
        hit[cy, cx] = True
    return float(hit.mean())


def calibrate_intrinsics(views: list[BoardView], image_size: tuple[int, int]) -> IntrinsicsResult:
    """Fit camera matrix and (k1, k2, p1, p2, k3) to board views with `cv2.calibrateCamera`."""
    if len(views) < 4:
        raise ValueError(f"need at least 4 board views, got {len(views)}")
    obj = [v.obj for v in views]
    img = [v.img for v in views]
    rms, k, d, rvecs, tvecs = cv2.calibrateCamera(obj, img, image_size, None, None)
    per_view = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, k, d)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i) ** 2, axis=1)))))
    return IntrinsicsResult(
        camera_matrix=k,
        dist_coeffs=np.asarray(d, float).ravel()[:5],
        rms_px=float(rms),
        per_view_rms_px=np.array(per_view),
        coverage=coverage(views, image_size),
        views=len(views),
        corners=int(sum(len(v.obj) for v in views)),
        image_size=image_size,
    )
