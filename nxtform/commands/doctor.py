"""`nxtform doctor`: one table of what a lab needs and what is wrong, each row ok or what to do.

Bluetooth (Python's RFCOMM sockets, adapters, rfcomm device files), NXTs on USB, each fleet
brick (battery, firmware, the lease's opcode 0x21), the camera (devices, opening at the
calibration's size and rate with the exposure locked), the calibration files and the real-time
limits. `--dry-run` checks the same against the simulated world (`nxtform.bringup.dry_run`).
Exit code 0 when every row is ok, 1 when something needs doing, 2 for bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from nxtform.errors import UsageError


def register(subparsers: Any) -> None:
    """Add the `doctor` subcommand."""
    p = subparsers.add_parser("doctor", help="check the lab: bricks, camera, calibration, "
                              "scheduling; each row ok or what to do",
                              description=__doc__.splitlines()[0])
    p.add_argument("--dry-run", action="store_true",
                   help="check against the simulated world, as fly --dry-run runs")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"))
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"))
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"),
                   help="camera calibration (intrinsics and floor pose)")
    p.add_argument("--camera-device", type=Path, default=Path("configs/camera_device.yaml"),
                   help="the camera device: index, size, fps, fixed exposure")
    p.add_argument("--motors", type=Path, default=Path("calibration/motors.yaml"))
    p.add_argument("--root", type=Path, default=Path("/"),
                   help="where the system's /sys, /dev and /proc are (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=8.0, metavar="S",
                   help="seconds each brick may take to answer (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="the rows as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check everything, print the table (or JSON); 0 when all ok, else 1."""
    if not args.timeout > 0:
        raise UsageError(f"--timeout: expected a number of seconds > 0, got {args.timeout!r}")
    if not args.root.is_dir():
        raise UsageError(f"--root {args.root}: not a folder")
    from nxtform.bringup.lab import DoctorOptions, lab_rows
    from nxtform.bringup.report import as_json, table
    from nxtform.bringup.rows import System

    o = DoctorOptions(args.fleet, args.arena, args.camera, args.camera_device, args.motors,
                      args.timeout)
    system = System(root=args.root)
    if args.dry_run:
        from nxtform.bringup.dry_run import dry_run_rows

        rows = dry_run_rows(o, system)
        title = f"nxtform doctor --dry-run: {o.fleet} against the simulated world"
    else:
        rows = lab_rows(o, system)
        title = f"nxtform doctor: {o.fleet}" + ("" if str(args.root) == "/" else
                                                f" (system root {args.root})")
    print(as_json(rows, args.dry_run) if args.json else table(rows, title))
    return 0 if all(r.ok for r in rows) else 1
