"""`nxtform record`: save camera frames as a video, with each frame's capture time.

The capture times go to `<out>.times.csv` (frame, t_capture on the monotonic clock), which
`nxtform track` reads back. FFV1 in .mkv is lossless; MJPG in .avi is smaller.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from nxtform.cli import UsageError
from nxtform.commands._inputs import HelpFormatter, count, number, output_file
from nxtform.vision.camera import (
    DeviceSettings,
    DeviceSource,
    FrameSource,
    load_device_settings,
)

CODECS = ("FFV1", "MJPG")
# OpenCV reads an index of 100 and above as a backend (CAP_V4L2 + n, say), and a negative one
# crashes its V4L2 backend: a device index is 0 to 99.
MAX_CAMERA_INDEX = 99


EPILOG = """\
examples:
  nxtform record --out clip.mkv --seconds 10                camera 0, FFV1 (lossless)
  nxtform record --device-config configs/camera_device.yaml --out clip.avi --seconds 5
  nxtform record --synthetic --out clip.mkv --frames 60      a dry run's camera, no hardware
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `record` subcommand."""
    p = subparsers.add_parser("record", help="record camera frames with timestamps",
                              description=__doc__, epilog=EPILOG,
                              formatter_class=HelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--camera-index", type=count("a camera index", 0, MAX_CAMERA_INDEX),
                     default=0, metavar="N", help="camera device index (/dev/videoN)")
    src.add_argument("--synthetic", action="store_true",
                     help="record hw_mock's synthetic camera (default fleet at rest)")
    p.add_argument("--out", required=True, type=Path, metavar="FILE",
                   help="video file: .mkv for FFV1 (lossless), .avi for MJPG")
    p.add_argument("--seconds", type=number("seconds", 0.0, 24 * 3600.0, lo_open=True),
                   default=10.0, metavar="S", help="how long to record (default: %(default)s s)")
    p.add_argument("--frames", type=count("frames", 1), default=None, metavar="N",
                   help="stop after this many frames (default: --seconds alone)")
    p.add_argument("--fps", type=number("frames a second", 0.0, 1000.0, lo_open=True),
                   default=30.0, help="frame rate asked of the camera and written in the "
                                      "video (default: %(default)s frames/s)")
    p.add_argument("--codec", choices=CODECS, default=None,
                   help="default: FFV1 for .mkv, MJPG otherwise")
    p.add_argument("--device-config", type=Path, default=None, metavar="FILE",
                   help="YAML with index, width, height, fps, exposure, gain, focus, fourcc, "
                        "e.g. configs/camera_device.yaml (default: none, --camera-index and "
                        "--fps)")
    p.add_argument("--exposure", type=number("an exposure (driver units)"), default=None,
                   help="fixed exposure, driver units (V4L2: 100 us steps) (default: auto)")
    p.add_argument("--gain", type=number("a gain (driver units)"), default=None,
                   help="fixed gain, driver units (default: the device's)")
    p.add_argument("--focus", type=number("a focus (driver units)"), default=None,
                   help="fixed focus, driver units (default: autofocus)")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="--synthetic: the robots drawn")
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"), metavar="FILE",
                   help="--synthetic: the arena drawn")
    p.add_argument("--calib", type=Path, default=Path("calibration/camera.yaml"),
                   metavar="FILE", help="--synthetic: the camera calibration it draws with")
    p.set_defaults(func=run)


def _synthetic(args: argparse.Namespace) -> FrameSource:
    """hw_mock's camera looking at the fleet standing on a ring, for a dry run."""
    from hw_mock.camera import SyntheticCamera
    from nxtform.config import load_arena, load_fleet
    from nxtform.vision.calibration import CameraCalibration
    from nxtform.vision.camera import SyntheticSource

    fleet, arena = load_fleet(args.fleet), load_arena(args.arena)
    cam = SyntheticCamera(CameraCalibration.load(args.calib), fleet, arena)
    n = len(fleet.robots)
    cx, cy = arena.centre
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    poses = np.column_stack([cx + 1.0 * np.cos(ang), cy + 0.8 * np.sin(ang), ang])
    return SyntheticSource(cam, lambda t: poses, fps=args.fps)


def write_video(source: FrameSource, out: Path, codec: str, fps: float, seconds: float,
                max_frames: int | None = None) -> int:
    """Write frames from `source` to `out` and their times to `<out>.times.csv`."""
    writer = None
    times = ["frame,t_capture"]
    count = 0
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline and (max_frames is None or count < max_frames):
            frame = source.read(timeout_s=2.0)
            if frame is None:
                break
            img = frame.image
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*codec), fps, (w, h),
                                         isColor=img.ndim == 3)
                if not writer.isOpened():
                    raise UsageError(f"{out}: cannot write a {codec} video (expected .mkv for "
                                     "FFV1 or .avi for MJPG, in a folder that can be written)")
            writer.write(img)
            times.append(f"{count},{frame.t_capture:.6f}")
            count += 1
    finally:
        if writer is not None:
            writer.release()
        source.close()
    out.with_name(out.name + ".times.csv").write_text("\n".join(times) + "\n")
    return count


def run(args: argparse.Namespace) -> int:
    """Record until `--seconds` or `--frames`."""
    out = output_file(args.out, "--out")
    out.parent.mkdir(parents=True, exist_ok=True)
    codec = args.codec or ("FFV1" if out.suffix.lower() == ".mkv" else "MJPG")
    if args.synthetic:
        source = _synthetic(args)
    else:
        base = (load_device_settings(args.device_config) if args.device_config
                else DeviceSettings(index=args.camera_index, fps=args.fps))
        settings = dataclasses.replace(
            base,
            exposure=base.exposure if args.exposure is None else args.exposure,
            gain=base.gain if args.gain is None else args.gain,
            focus=base.focus if args.focus is None else args.focus,
        )
        source = DeviceSource(settings)
    n = write_video(source, out, codec, args.fps, args.seconds, args.frames)
    if n == 0:
        raise UsageError("no frames came from the camera")
    print(f"{n} frames -> {out} (+ {out.name}.times.csv)", file=sys.stderr)
    return 0
