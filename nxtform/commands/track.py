"""`nxtform track`: track a recording (video file or image folder) offline into a CSV of poses."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from nxtform.cli import UsageError
from nxtform.commands._inputs import HelpFormatter, number, output_file
from nxtform.config import load_markers
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import open_recording
from nxtform.vision.tracker import Tracker

COLUMNS = ("frame", "t", "name", "marker_id", "x", "y", "theta")


EPILOG = """\
examples:
  nxtform record --synthetic --out clip.mkv --frames 60   a dry run's camera, 60 frames
  nxtform track --video clip.mkv --out poses.csv
  nxtform track --video frames/ --fps 15 --camera calibration/camera.yaml
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `track` subcommand."""
    p = subparsers.add_parser("track", help="track a recording offline into poses.csv",
                              description=__doc__, epilog=EPILOG,
                              formatter_class=HelpFormatter)
    p.add_argument("--video", required=True, type=Path, metavar="PATH",
                   help="video file (with optional <video>.times.csv, as `nxtform record` "
                        "writes) or a folder of images")
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   metavar="FILE", help="camera calibration")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="fleet (marker ids, sizes, heights)")
    p.add_argument("--out", type=Path, default=Path("poses.csv"), metavar="FILE",
                   help="CSV: " + ",".join(COLUMNS))
    p.add_argument("--fps", type=number("frames a second", 0.0, 1000.0, lo_open=True),
                   default=30.0,
                   help="frame rate of an image folder without times.csv (default: "
                        "%(default)s frames/s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Track every frame; one CSV row per robot seen in a frame."""
    out = output_file(args.out, "--out")
    fleet = load_markers(args.fleet)
    calib = CameraCalibration.load(args.camera)
    source = open_recording(args.video, args.fps)
    tracker = Tracker(fleet, calib)
    names = fleet.names()
    ids = [r.marker_id for r in fleet.robots]
    frames = rows = 0
    counts = [0] * len(names)
    res = None
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with out.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            while (frame := source.read(1.0)) is not None:
                h, wd = frame.image.shape[:2]
                if (wd, h) != calib.image_size:
                    raise UsageError(
                        f"{args.video}: frames are {wd}x{h} but {args.camera} is for "
                        f"{calib.image_size[0]}x{calib.image_size[1]}")
                res = tracker.update(frame.image, frame.t_capture)
                frames += 1
                for i in res.seen.nonzero()[0]:
                    x, y, th = res.poses[i]
                    w.writerow([frame.index, f"{frame.t_capture:.6f}", names[i], ids[i],
                                f"{x:.6f}", f"{y:.6f}", f"{th:.6f}"])
                    counts[i] += 1
                    rows += 1
    finally:
        source.close()
    if frames == 0:
        raise UsageError(f"{args.video}: no frames")
    seen = ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True))
    print(f"{frames} frames, {rows} poses -> {out}", file=sys.stderr)
    print(f"frames seen per robot: {seen}", file=sys.stderr)
    if res is not None:
        unknown = ", ".join(f"{k}x{v}" for k, v in sorted(res.unknown_by_id.items())) or "none"
        print(f"unknown marker ids ignored: {res.unknown_ids} ({unknown}); "
              f"rejected jumps: {res.rejected_jumps}; wrong size: {res.rejected_size}; "
              f"found only by the safety net: {res.net_rescues}, not by it either: "
              f"{res.net_misses}",
              file=sys.stderr)
    return 0
