"""`nxtform calibrate`: camera intrinsics from ChArUco views, the camera's pose over the floor.

Each calibration target is one sub-subcommand registered from TARGETS; to add one (e.g.
`motors`), write a `register_<name>(sub)` that adds a parser with `func` and append it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nxtform.cli import UsageError
from nxtform.config import load_arena
from nxtform.vision.calibration import CameraCalibration, default_camera
from nxtform.vision.camera import frames_of, open_source


def _add_source(p: argparse.ArgumentParser) -> None:
    """The image source options shared by the targets."""
    p.add_argument("--camera-index", type=int, default=None, help="camera device index")
    p.add_argument("--video", default=None, help="video file")
    p.add_argument("--images", default=None, help="folder of images")
    p.add_argument("--synthetic", action="store_true",
                   help="use hw_mock's synthetic camera (the default camera) instead")


def register_intrinsics(sub: argparse._SubParsersAction) -> None:
    """`calibrate intrinsics`: camera matrix and distortion from ChArUco board views."""
    p = sub.add_parser("intrinsics", help="camera matrix and distortion from ChArUco views",
                       description="Show the board (see `nxtform markers`) at many places and "
                       "angles, near every edge and corner of the image.")
    _add_source(p)
    p.add_argument("--out", default="calibration/camera.yaml",
                   help="file to write (its pose is kept if it exists)")
    p.add_argument("--max-views", type=int, default=40)
    p.add_argument("--step", type=int, default=1, help="use every n-th frame of a video")
    p.set_defaults(func=run_intrinsics)


def register_floor(sub: argparse._SubParsersAction) -> None:
    """`calibrate floor`: camera pose from the reference markers of the arena."""
    p = sub.add_parser("floor", help="camera pose over the floor from reference markers",
                       description="Needs intrinsics first; the reference markers must lie at "
                       "the positions given in the arena file.")
    _add_source(p)
    p.add_argument("--calib", default="calibration/camera.yaml", help="intrinsics to use")
    p.add_argument("--arena", default="configs/arena.yaml")
    p.add_argument("--out", default=None, help="file to write (default: --calib)")
    p.add_argument("--frames", type=int, default=15, help="frames to average")
    p.set_defaults(func=run_floor)


TARGETS: list[Callable[[argparse._SubParsersAction], None]] = [register_intrinsics,
                                                               register_floor]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `calibrate` with one sub-subcommand per target."""
    p = subparsers.add_parser("calibrate", help="calibrate the camera (intrinsics, floor)",
                              description=__doc__)
    sub = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    for add in TARGETS:
        add(sub)


def _images(args: argparse.Namespace, limit: int, step: int = 1) -> list[np.ndarray]:
    """Frames from the source named on the command line."""
    src = open_source(args.camera_index, args.video, args.images)
    try:
        return [f.image for f in frames_of(src, limit=limit, step=step)]
    finally:
        src.close()


def run_intrinsics(args: argparse.Namespace) -> int:
    """Detect the board in the views, fit, report, write."""
    from nxtform.vision.charuco import BoardDetector, calibrate_intrinsics

    if args.synthetic:
        from hw_mock.camera import BoardViews
        from nxtform.vision.markers import charuco_board

        images = BoardViews(default_camera(), charuco_board(), seed=0).covering_views(
            args.max_views)
    else:
        images = _images(args, limit=20 * args.max_views, step=args.step)
    if not images:
        raise UsageError("no images came from the source")
    det = BoardDetector()
    views = [v for i, img in enumerate(images) if (v := det.find(img, i)) is not None]
    if len(views) > args.max_views:
        keep = np.linspace(0, len(views) - 1, args.max_views).round().astype(int)
        views = [views[k] for k in keep]
    if len(views) < 4:
        raise UsageError(f"the board was found in {len(views)} of {len(images)} images; "
                         "need at least 4")
    h, w = images[0].shape[:2]
    res = calibrate_intrinsics(views, (w, h))
    print(res.report())
    out = Path(args.out)
    if out.exists():
        old = CameraCalibration.load(out)
        rvec, tvec = old.rvec, old.tvec
    else:
        d = default_camera()
        rvec, tvec = d.rvec, d.tvec
        print("no pose yet: run `nxtform calibrate floor` next", file=sys.stderr)
    CameraCalibration((w, h), res.camera_matrix, res.dist_coeffs, rvec, tvec, res.rms_px).save(out)
    print(f"wrote {out}")
    return 0


def run_floor(args: argparse.Namespace) -> int:
    """Average reference-marker corners over frames, fit the pose, report, write."""
    from nxtform.vision.floor import average_corners, fit_floor_pose

    arena = load_arena(args.arena)
    if not arena.reference_markers:
        raise UsageError(f"{args.arena}: no reference_markers to calibrate the floor with")
    intr = CameraCalibration.load(args.calib)
    if args.synthetic:
        from hw_mock.camera import SyntheticCamera
        from nxtform.config import mock_fleet

        cam = SyntheticCamera(default_camera(), mock_fleet(1), arena, seed=0)
        away = np.array([[arena.centre[0], arena.centre[1], 0.0]])
        images = [cam.render(away, i / 30)[0] for i in range(args.frames)]
    else:
        images = _images(args, limit=args.frames)
    if not images:
        raise UsageError("no images came from the source")
    h, w = images[0].shape[:2]
    if (w, h) != intr.image_size:
        raise UsageError(f"images are {w}x{h} but {args.calib} is for "
                         f"{intr.image_size[0]}x{intr.image_size[1]}")
    corners = average_corners(images, {m.marker_id for m in arena.reference_markers})
    try:
        res = fit_floor_pose(intr, arena, corners)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(res.report())
    out = Path(args.out or args.calib)
    intr.with_pose(res.rvec, res.tvec, res.rms_px).save(out)
    centre = intr.with_pose(res.rvec, res.tvec).centre
    print(f"camera at ({centre[0]:.3f}, {centre[1]:.3f}, {centre[2]:.3f}) m; wrote {out}")
    return 0
