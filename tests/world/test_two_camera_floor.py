"""Two cameras put on one floor frame by the reference markers they share: each camera's pose
fitted (`vision.floor.fit_floor_pose`, what `calibrate floor` does) to the markers in its view of
the synthetic world's longer floor, from intrinsics alone; the markers of the overlap land
within a couple of millimetres of each other from both cameras, and so does a robot there."""

from __future__ import annotations

import dataclasses

import numpy as np

from hw_mock.camera import SyntheticCamera
from nxtform.config import ArenaConfig, mock_fleet
from nxtform.vision.aruco import MarkerDetector
from nxtform.vision.calibration import default_camera, intersect_plane
from nxtform.vision.floor import average_corners
from nxtform.vision.fusion_floor import edge_markers, fit_floor_of_cameras, row_of_cameras

FLOOR = ArenaConfig(0.0, 0.0, 8.0, 3.0)
ROBOT = np.array([[4.0, 1.5, 0.7]])  # in the overlap


def test_reference_markers_shared_in_the_overlap_put_both_cameras_on_one_floor():
    arena = dataclasses.replace(FLOOR, reference_markers=edge_markers(FLOOR))
    ids = {m.marker_id for m in arena.reference_markers}
    true = dict(zip(("a", "b"), row_of_cameras(FLOOR, 2), strict=True))
    wrong = default_camera()  # intrinsics right, pose anywhere: the fit finds the pose
    intr = {n: c.with_pose(wrong.rvec, wrong.tvec) for n, c in true.items()}
    images = {n: [SyntheticCamera(c, mock_fleet(1), arena, seed=k).render(ROBOT, k / 30)[0]
                  for k in range(4)] for n, c in true.items()}
    corners = {n: average_corners(imgs, ids) for n, imgs in images.items()}
    fof = fit_floor_of_cameras(intr, arena, corners)
    for n, fit in fof.fits.items():
        got = intr[n].with_pose(fit.rvec, fit.tvec)
        assert np.linalg.norm(got.centre - true[n].centre) < 0.01, n
        assert max(fit.residual_mm.values()) < 2.0
    assert len(fof.shared_mm) >= 4 and max(fof.shared_mm.values()) < 2.0, fof.shared_mm
    assert "apart" in fof.report()
    # a robot in the overlap: both cameras, each by its own fitted pose, put it in one place
    det = MarkerDetector()
    placed = []
    for n, fit in fof.fits.items():
        d = det.detect(images[n][0])
        k = int(np.flatnonzero(d.ids == 1)[0])
        calib = intr[n].with_pose(fit.rvec, fit.tvec)
        placed.append(intersect_plane(calib, d.corners[k], 0.12)[:, :2].mean(axis=0))
    assert np.linalg.norm(placed[0] - placed[1]) < 0.003
    assert all(np.linalg.norm(p - ROBOT[0, :2]) < 0.003 for p in placed)
    print(f"\n{fof.report()}\nrobot placed {1000 * np.linalg.norm(placed[0] - placed[1]):.2f}"
          " mm apart by the two cameras")
    # without markers in the overlap, the agreement is not checked, and the report says so
    overlap = set(fof.shared_mm)
    alone = {n: {k: v for k, v in c.items() if k not in overlap} for n, c in corners.items()}
    assert "not checked" in fit_floor_of_cameras(intr, arena, alone).report()
