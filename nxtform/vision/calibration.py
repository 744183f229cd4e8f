"""Camera model: intrinsics, lens distortion and pose over the floor; rays to planes.

`CameraCalibration` is what `nxtform calibrate` writes to `calibration/camera.yaml` and what the
tracker and the synthetic camera read. The pose (`rvec`, `tvec`) maps world points (the floor
frame, z up, metres) into the camera frame: ``X_cam = R(rvec) @ X_world + tvec``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from nxtform.config import ConfigError, read_yaml
from nxtform.geometry import Array

KEYS = ("image_size", "camera_matrix", "dist_coeffs", "rvec", "tvec", "rms_reprojection_px")
# Undistortion iterates to convergence: the default 5 fixed iterations leave errors at corners.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10)


def look_at(position: Array, target: Array, up: Array | None = None) -> tuple[Array, Array]:
    """World-to-camera (rvec, tvec) of a camera at `position` whose optical axis hits `target`.

    The image's "up" (-y_cam) points along `up` projected on the image plane (default +y world),
    so a camera above the floor sees the floor unmirrored with world +x to the right.
    """
    pos = np.asarray(position, float)
    z = np.asarray(target, float) - pos
    z /= np.linalg.norm(z)
    up_w = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, float)
    y = -(up_w - np.dot(up_w, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])  # rows: camera axes in world
    rvec, _ = cv2.Rodrigues(R)
    return rvec.ravel(), -R @ pos


@dataclass
class CameraCalibration:
    """Pinhole camera with 5-term distortion, at a pose over the floor (world to camera)."""

    image_size: tuple[int, int]
    camera_matrix: Array
    dist_coeffs: Array
    rvec: Array
    tvec: Array
    rms_reprojection_px: float = 0.0

    def __post_init__(self) -> None:
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        self.camera_matrix = np.asarray(self.camera_matrix, float).reshape(3, 3)
        self.dist_coeffs = np.asarray(self.dist_coeffs, float).reshape(5)
        self.rvec = np.asarray(self.rvec, float).reshape(3)
        self.tvec = np.asarray(self.tvec, float).reshape(3)
        self.rms_reprojection_px = float(self.rms_reprojection_px)

    @property
    def rotation(self) -> Array:
        """World-to-camera rotation matrix."""
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def centre(self) -> Array:
        """Camera centre in world coordinates."""
        return -self.rotation.T @ self.tvec

    def project(self, points: Array) -> Array:
        """Pixel coordinates `(N, 2)` of world points `(N, 3)`, with distortion."""
        pts = np.asarray(points, float).reshape(-1, 1, 3)
        img, _ = cv2.projectPoints(pts, self.rvec, self.tvec, self.camera_matrix, self.dist_coeffs)
        return img.reshape(-1, 2)

    def normalized(self, pixels: Array) -> Array:
        """Undistorted normalized image coordinates `(N, 2)` of pixels `(N, 2)`."""
        px = np.asarray(pixels, float).reshape(-1, 1, 2)
        out = cv2.undistortPoints(
            px, self.camera_matrix, self.dist_coeffs, criteria=UNDISTORT_CRITERIA
        )
        return out.reshape(-1, 2)

    def rays(self, pixels: Array) -> Array:
        """Unit-free world directions `(N, 3)` of the rays through pixels `(N, 2)`."""
        n = self.normalized(pixels)
        d_cam = np.concatenate([n, np.ones((len(n), 1))], axis=1)
        return d_cam @ self.rotation  # R.T @ d for each row

    def with_pose(self, rvec: Array, tvec: Array, rms: float | None = None) -> CameraCalibration:
        """A copy with another pose (and optionally another reprojection figure)."""
        return CameraCalibration(
            self.image_size,
            self.camera_matrix.copy(),
            self.dist_coeffs.copy(),
            rvec,
            tvec,
            self.rms_reprojection_px if rms is None else rms,
        )

    def to_dict(self) -> dict[str, object]:
        """Plain YAML-ready mapping with exactly the keys of `calibration/camera.yaml`."""
        return {
            "image_size": [int(v) for v in self.image_size],
            "camera_matrix": [[float(v) for v in row] for row in self.camera_matrix],
            "dist_coeffs": [float(v) for v in self.dist_coeffs],
            "rvec": [float(v) for v in self.rvec],
            "tvec": [float(v) for v in self.tvec],
            "rms_reprojection_px": float(self.rms_reprojection_px),
        }

    def save(self, path: str | Path) -> None:
        """Write the calibration as YAML (creates the parent folder)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        text = "# Camera calibration written by `nxtform calibrate`; units: pixels, metres.\n"
        text += "# rvec, tvec map world (floor, z up) to camera: X_cam = R(rvec) X_world + tvec.\n"
        text += yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)
        p.write_text(text, encoding="utf-8")

    @staticmethod
    def load(path: str | Path) -> CameraCalibration:
        """Read and validate a calibration file; errors name the file and the key."""
        check_text_file(path, "a camera calibration (the YAML `nxtform calibrate` writes)")
        sec = read_yaml(path)
        w, h = sec.vector("image_size", 2)
        if w < 1 or h < 1 or w != int(w) or h != int(h):
            raise sec.fail("image_size", "two whole numbers >= 1 (width, height)", [w, h])
        k = _matrix(sec.raw("camera_matrix"), (3, 3), sec.where("camera_matrix"))
        if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0, 0, 1]):
            raise sec.fail("camera_matrix", "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        dist = _matrix(sec.raw("dist_coeffs"), (5,), sec.where("dist_coeffs"))
        rvec = _matrix(sec.raw("rvec"), (3,), sec.where("rvec"))
        tvec = _matrix(sec.raw("tvec"), (3,), sec.where("tvec"))
        rms = sec.number("rms_reprojection_px", min=0.0)
        sec.done()
        return CameraCalibration((int(w), int(h)), k, dist, rvec, tvec, rms)


# What a file that is not text starts with: a video, an image, an archive. A NUL byte in the
# first few kilobytes is the common sign; undecodable UTF-8 there is the other.
_SNIFF_BYTES = 4096


def check_text_file(path: str | Path, expected: str) -> None:
    """ConfigError naming `path` and what was `expected` when the file holds binary data (a
    video or an image given where a YAML file belongs); a missing file or a folder is left to
    the reader, whose message says so."""
    p = Path(path)
    if not p.is_file():
        return
    try:
        with p.open("rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except OSError:
        return  # the reader says why it cannot be read
    binary = b"\0" in head
    if not binary:
        try:
            head.decode("utf-8")
        except UnicodeDecodeError as exc:
            binary = exc.start < len(head) - 3  # not a character cut at the end of the read
    if binary:
        kind = f" ({p.suffix} file)" if p.suffix.lower() not in (".yaml", ".yml") else ""
        raise ConfigError(f"{p}: expected {expected}, got binary data{kind}")


def _matrix(value: object, shape: tuple[int, ...], where: str) -> Array:
    """A finite float array of exactly `shape`, or a ConfigError naming `where`."""
    want = "x".join(str(s) for s in shape)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a {want} matrix of numbers, got {value!r}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ConfigError(
            f"{where}: expected a {want} matrix of numbers, got shape "
            f"{'x'.join(str(s) for s in arr.shape) or 'scalar'}"
        )
    return arr


def intersect_plane(calib: CameraCalibration, pixels: Array, height: float | Array) -> Array:
    """World points `(N, 3)` where the rays through `pixels` `(N, 2)` meet the plane z = height.

    `height` is one number or one per pixel. Rays parallel to the plane give NaN.
    """
    d = calib.rays(pixels)
    c = calib.centre
    h = np.broadcast_to(np.asarray(height, float), (len(d),))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (h - c[2]) / d[:, 2]
    s = np.where(s > 0, s, np.nan)
    return c + s[:, None] * d


# The default camera of the dry run (hw_mock draws with it; calibration/camera.yaml holds it):
# 1280x720, 2.9 m over the middle of the 4 x 3 m arena, tilted 1 degree, f = 650 px, mild barrel.
DEFAULT_IMAGE_SIZE = (1280, 720)
DEFAULT_HEIGHT_M = 2.9
DEFAULT_F_PX = 650.0
DEFAULT_DIST = (-0.06, 0.015, 0.0004, -0.0003, 0.0)


def default_camera(
    arena_centre: tuple[float, float] = (2.0, 1.5),
    height_m: float = DEFAULT_HEIGHT_M,
    f_px: float = DEFAULT_F_PX,
    tilt_deg: float = 1.0,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
    dist: tuple[float, ...] = DEFAULT_DIST,
) -> CameraCalibration:
    """A camera over `arena_centre` at `height_m`, tilted `tilt_deg` about world x."""
    w, h = image_size
    k = np.array([[f_px, 0.0, (w - 1) / 2], [0.0, f_px, (h - 1) / 2], [0.0, 0.0, 1.0]])
    cx, cy = arena_centre
    pos = np.array([cx, cy - height_m * np.tan(np.radians(tilt_deg)), height_m])
    rvec, tvec = look_at(pos, np.array([cx, cy, 0.0]))
    return CameraCalibration(image_size, k, np.array(dist, float), rvec, tvec, 0.0)
