"""One pose per robot from several cameras' sightings of it: inverse-variance weighting.

Each camera agent gives each sighting a 1-sigma (`image_sigma`) that grows with the marker's
distance from the image centre: near the edge of the view the lens model's residual, the
oblique view of the marker and a marker partly out of the image all grow, and there a robot is
about to leave that camera. It is a model (SIGMA0_M at the centre, 2x at the image's corner),
not a measured figure: with two sightings of one frame it decides the blend, so a robot that
crosses an overlap moves its weight smoothly from one camera to the next instead of jumping at
a border. Headings are blended as unit vectors with the same weights. A handful of sightings a
robot: plain Python floats, no numpy (its fixed cost would be most of the work).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration

# The tracker's 1-sigma of a marker's centre at the image centre (m), rounded up: on the dry
# run's camera a robot driven across two views was off by 0.1 mm median, 0.9 mm at most
# (tests/agents/test_camera_agents.py); docs/vision.md has p95 0.05 mm on the accuracy camera.
SIGMA0_M = 0.0005

Sighting = tuple[float, float, float, float]  # x, y, theta, sigma_m


def image_sigma(calib: CameraCalibration, pixels: Array) -> Array:
    """1-sigma (m) of sightings at `pixels` (N, 2): SIGMA0_M x (1 + (r / r_corner)^2), r the
    distance from the principal point, r_corner that of the image's farthest corner."""
    px = np.asarray(pixels, float).reshape(-1, 2)
    c = calib.camera_matrix[:2, 2]
    w, h = calib.image_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    r_corner = float(np.max(np.linalg.norm(corners - c, axis=1)))
    r = np.linalg.norm(px - c, axis=1)
    return SIGMA0_M * (1.0 + (r / r_corner) ** 2)


def fuse(sightings: Iterable[Sighting]) -> Sighting | None:
    """The inverse-variance blend of one robot's sightings (x, y, theta, sigma), with its
    sigma (1 / sqrt of the summed weights); None for none."""
    sw = sx = sy = sc = ss = 0.0
    for x, y, th, sig in sightings:
        w = 1.0 / (sig * sig)
        sw += w
        sx += w * x
        sy += w * y
        sc += w * math.cos(th)
        ss += w * math.sin(th)
    if sw == 0.0:
        return None
    return sx / sw, sy / sw, math.atan2(ss, sc), 1.0 / math.sqrt(sw)


def fuse_rates(rates: Iterable[tuple[float, float, float, float]]
               ) -> tuple[float, float, float]:
    """The same weights' blend of velocities (vx, vy, omega, sigma of the sighting)."""
    sw = sx = sy = so = 0.0
    for vx, vy, om, sig in rates:
        w = 1.0 / (sig * sig)
        sw += w
        sx += w * vx
        sy += w * vy
        so += w * om
    return (sx / sw, sy / sw, so / sw) if sw > 0.0 else (0.0, 0.0, 0.0)
