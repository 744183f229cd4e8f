"""The camera's pose over the floor from reference markers fixed at surveyed positions."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from nxtform.config import ArenaConfig, ReferenceMarker
from nxtform.geometry import Array
from nxtform.vision.aruco import MarkerDetector, to_gray
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.markers import marker_corners_local


def reference_corners(m: ReferenceMarker) -> Array:
    """World corners (4, 3) of a floor marker in ArUco order; its top edge faces +y turned
    by its yaw (counter-clockwise)."""
    c, s = np.cos(m.yaw), np.sin(m.yaw)
    local = marker_corners_local(m.size_m)
    xy = local @ np.array([[c, s], [-s, c]]) + np.array([m.x, m.y])
    return np.column_stack([xy, np.zeros(4)])


@dataclass
class FloorResult:
    """Camera pose fitted to the reference markers, with its residuals."""

    rvec: Array
    tvec: Array
    rms_px: float
    markers_used: list[int]
    residual_mm: dict[int, float]  # per marker: centre error on the floor, millimetres

    def report(self) -> str:
        """A few lines for the terminal."""
        lines = [f"reference markers used: {', '.join(str(i) for i in self.markers_used)}",
                 f"rms reprojection error: {self.rms_px:.3f} px"]
        for mid, e in self.residual_mm.items():
            lines.append(f"  marker {mid}: {e:.2f} mm")
        return "\n".join(lines)


def average_corners(images: Iterable[Array], ids: set[int],
                    detector: MarkerDetector | None = None) -> dict[int, Array]:
    """Mean image corners (4, 2) of each wanted marker over the frames where it was seen."""
    det = detector or MarkerDetector()
    sums: dict[int, list[Array]] = {}
    for img in images:
        d = det.detect(to_gray(img))
        for mid, c in zip(d.ids, d.corners, strict=True):
            if int(mid) in ids:
                sums.setdefault(int(mid), []).append(c)
    return {k: np.mean(v, axis=0) for k, v in sums.items()}


def fit_floor_pose(intrinsics: CameraCalibration, arena: ArenaConfig,
                   corners: dict[int, Array]) -> FloorResult:
    """World-to-camera pose from the image corners of reference markers (at least 2 seen)."""
    refs = {m.marker_id: m for m in arena.reference_markers}
    used = sorted(k for k in corners if k in refs)
    if len(used) < 2:
        seen = ", ".join(str(k) for k in sorted(corners)) or "none"
        raise ValueError(f"need at least 2 of the reference markers "
                         f"{sorted(refs)} in view, saw: {seen}")
    obj = np.concatenate([reference_corners(refs[k]) for k in used])
    img = np.concatenate([corners[k] for k in used]).astype(np.float64)
    k_mat, dist = intrinsics.camera_matrix, intrinsics.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, img, k_mat, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ValueError("the reference markers do not give a camera pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k_mat, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k_mat, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    calib = intrinsics.with_pose(rvec.ravel(), tvec.ravel(), rms)
    from nxtform.vision.calibration import intersect_plane

    residual = {}
    for k in used:
        w = intersect_plane(calib, corners[k], 0.0)[:, :2].mean(axis=0)
        residual[k] = float(np.hypot(w[0] - refs[k].x, w[1] - refs[k].y) * 1000)
    return FloorResult(rvec.ravel(), tvec.ravel(), rms, used, residual)
