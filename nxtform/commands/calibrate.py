"""`nxtform calibrate`: camera intrinsics from ChArUco views, the camera's pose over the floor,
and each robot's motors (gain and deadband) from a sweep of powers watched by the camera.

Each calibration target is one sub-subcommand registered from TARGETS; to add one, write a
`register_<name>(sub)` that adds a parser with `func` and append it (as `motors` is).

The motor sweep and fit live in `nxtform.calibrate` (they see both camera and bricks); the
dry run's rig (`dry_run_rig`) starts a world process on held time as `fly --dry-run --fast`
does and reaches it through its devices and control socket, as hardware.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nxtform.calibrate.first_flight import CheckPlan
from nxtform.calibrate.motor_sweep import MARGIN_M, CalibrationError, Rig, SweepPlan
from nxtform.cli import UsageError
from nxtform.config import ArenaConfig, ConfigError, FleetConfig, load_arena, load_fleet
from nxtform.drive.diffdrive import MotorCalibration
from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration, default_camera
from nxtform.vision.camera import frames_of, open_source

USER_HELP = """\
Calibrate, in this order: the camera's lens (intrinsics, once per camera), its pose over the
floor (floor, whenever the camera moves), then each robot's motors (motors). Before the first
flight, `calibrate motors --check` finds wiring mistakes (ports swapped, a motor reversed, a
marker turned, a robot that does not move). See docs/calibration.md.
"""


def _add_source(p: argparse.ArgumentParser) -> None:
    """The image source options shared by the targets."""
    p.add_argument("--camera-index", type=int, default=None,
                   help="camera device index, e.g. 0 for /dev/video0 (one of the three "
                   "sources is needed)")
    p.add_argument("--video", default=None, help="video file to read frames from")
    p.add_argument("--images", default=None, help="folder of images to read")
    p.add_argument("--synthetic", action="store_true",
                   help="no camera: views rendered by the simulator (for trying it out)")


def register_intrinsics(sub: argparse._SubParsersAction) -> None:
    """`calibrate intrinsics`: camera matrix and distortion from ChArUco board views."""
    p = sub.add_parser("intrinsics", help="camera matrix and distortion from ChArUco views",
                       description="Show the board (see `nxtform markers`) at many places and "
                       "angles, near every edge and corner of the image.")
    _add_source(p)
    p.add_argument("--out", default="calibration/camera.yaml",
                   help="file to write; the floor pose in it is kept if it exists "
                   "(default: %(default)s)")
    p.add_argument("--max-views", type=int, default=40,
                   help="most board views used, spread over those found (default: "
                   "%(default)s)")
    p.add_argument("--step", type=int, default=1,
                   help="use every n-th frame of a video (default: %(default)s)")
    p.set_defaults(func=run_intrinsics)


def register_floor(sub: argparse._SubParsersAction) -> None:
    """`calibrate floor`: camera pose from the reference markers of the arena; with several
    `--calib`, each camera's, and how far apart the cameras put the markers they share."""
    p = sub.add_parser("floor", help="camera pose over the floor from reference markers",
                       description="Needs intrinsics first; the reference markers must lie at "
                       "the positions given in the arena file. Several cameras over one floor: "
                       "one --calib each, and one source each in the same order (e.g. "
                       "--calib a.yaml --camera-index 0 --calib b.yaml --camera-index 2); the "
                       "report says how far apart neighbours put the markers both see.")
    p.add_argument("--camera-index", type=int, action="append", default=None,
                   help="camera device index, e.g. 0 for /dev/video0 (one of the three "
                   "sources is needed; one per --calib)")
    p.add_argument("--video", action="append", default=None,
                   help="video file to read frames from (one per --calib)")
    p.add_argument("--images", action="append", default=None,
                   help="folder of images to read (one per --calib)")
    p.add_argument("--synthetic", action="store_true",
                   help="no camera: views rendered by the simulator (for trying it out); with "
                   "several --calib, the dry run's row of cameras over the --arena floor "
                   "(`fly --dry-run --cameras N` writes such a floor and cameras)")
    p.add_argument("--calib", action="append", default=None,
                   help="camera file with the intrinsics; repeat for each camera of a floor "
                   "seen by several (default: calibration/camera.yaml)")
    p.add_argument("--arena", default="configs/arena.yaml",
                   help="arena file with the reference markers' positions (default: "
                   "%(default)s)")
    p.add_argument("--out", action="append", default=None,
                   help="file to write, one per --calib (default: the --calib files)")
    p.add_argument("--frames", type=int, default=15,
                   help="frames whose marker corners are averaged (default: %(default)s)")
    p.set_defaults(func=run_floor)


def register_motors(sub: argparse._SubParsersAction) -> None:
    """`calibrate motors`: gain and deadband of both motors of every robot."""
    p = sub.add_parser(
        "motors", help="motor gain and deadband of every robot, measured with the camera; "
        "--check: the first-flight wiring check",
        description="Drives all robots at once through held powers (ahead and back, turns in "
        "place), measures their motion with the camera and fits per motor wheel speed = gain * "
        "(|power| - deadband). Place the robots in view, 0.5 m apart, with about 0.6 m free "
        "ahead of each (at the default top power 70). Writes --out (entries of other robots in "
        "it are kept) and a PNG beside it. With --check it only runs each robot's wheels "
        "slowly, one, the other, then both, and names per robot what is wired wrong.")
    p.add_argument("--dry-run", action="store_true",
                   help="no hardware: a simulated world with mock bricks and a synthetic camera")
    p.add_argument("--fleet", default="configs/fleet.yaml",
                   help="fleet file: robots, markers, bricks, ports (default: %(default)s)")
    p.add_argument("--arena", default="configs/arena.yaml",
                   help="arena file (default: %(default)s)")
    p.add_argument("--camera", default="calibration/camera.yaml",
                   help="camera calibration file (default: %(default)s)")
    p.add_argument("--camera-index", type=int, default=0,
                   help="camera device index, not used with --dry-run (default: %(default)s)")
    p.add_argument("--robots", default=None,
                   help="comma-separated robot names (default: the whole fleet)")
    p.add_argument("--seed", type=int, default=1,
                   help="--dry-run: seed of the simulated world (default: %(default)s)")
    p.add_argument("--out", "--output", dest="out", default="calibration/motors.yaml",
                   help="calibration to write; the plot goes beside it as .png (default: "
                   "%(default)s)")
    p.add_argument("--powers", default=",".join(str(x) for x in SweepPlan().powers),
                   help="comma-separated power levels 1..100 (percent of full power), "
                   "spanning the deadband (default: %(default)s)")
    p.add_argument("--hold", type=float, default=SweepPlan().hold_s,
                   help="seconds each power is held (default: %(default)s)")
    p.add_argument("--settle", type=float, default=SweepPlan().settle_s,
                   help="seconds not measured at the start of each power (default: "
                   "%(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    c = p.add_argument_group("first-flight check (--check)")
    c.add_argument("--check", action="store_true",
                   help="only the wiring check: each robot's left motor, right motor, then "
                   "both, forward, slowly; nothing is calibrated or written to --out")
    c.add_argument("--check-power", type=int, default=CheckPlan().power,
                   help="power of the check's runs, 1..100 (default: %(default)s)")
    c.add_argument("--check-hold", type=float, default=CheckPlan().hold_s,
                   help="seconds each run of the check drives (default: %(default)s)")
    c.add_argument("--write-fix", action="store_true",
                   help="write what the fleet file can fix (swapped ports, both motors "
                   "reversed) into --fleet, keeping its comments and layout; the old file is "
                   "kept as .bak")
    c.add_argument("--inject-wiring", default="", metavar="MISTAKES",
                   help="--dry-run only: build the simulated robots with these mistakes, e.g. "
                   "r2=swapped,r3=left-reversed,r4=marker-rot-90,r1=unplugged-left,r5=off "
                   "(also right-reversed, both-reversed, unplugged-right; join with +; "
                   "default: none, every robot built as the fleet file says)")
    p.set_defaults(func=run_motors)


TARGETS: list[Callable[[argparse._SubParsersAction], None]] = [register_intrinsics,
                                                               register_floor, register_motors]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `calibrate` with one sub-subcommand per target."""
    p = subparsers.add_parser("calibrate",
                              help="calibrate the camera (intrinsics, floor) and the motors",
                              description=USER_HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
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


def _one_each(args: argparse.Namespace, n: int) -> list[argparse.Namespace]:
    """`calibrate floor`'s per-camera options (calib, source, out), one namespace a camera;
    each option given once per --calib or not at all."""
    calibs = args.calib or ["calibration/camera.yaml"]
    for opt in ("camera_index", "video", "images", "out"):
        got = getattr(args, opt)
        if got is not None and len(got) != n:
            raise UsageError(f"--{opt.replace('_', '-')}: expected one per --calib ({n}), got "
                             f"{len(got)}")
    if len(set(map(str, calibs))) != n:
        raise UsageError(f"--calib: expected each camera's own file, got {', '.join(calibs)}")
    return [argparse.Namespace(
        **{**vars(args), "calib": calibs[k],
           **{o: None if getattr(args, o) is None else getattr(args, o)[k]
              for o in ("camera_index", "video", "images", "out")}}) for k in range(n)]


def run_floor(args: argparse.Namespace) -> int:
    """One camera (one --calib): as ever. Several: each fitted, and their agreement."""
    per = _one_each(args, len(args.calib or [None]))
    if len(per) > 1:
        return run_floor_of_cameras(per)
    return run_floor_one(per[0])


def run_floor_one(args: argparse.Namespace) -> int:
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


def run_floor_of_cameras(per: list[argparse.Namespace]) -> int:
    """Several cameras over one floor: each camera's pose fitted to the reference markers in its
    own frames (`fusion_floor.fit_floor_of_cameras`), a line each and how far apart they put
    the markers two of them see; each calibration written. A camera is named by its file."""
    from nxtform.vision.floor import average_corners
    from nxtform.vision.fusion_floor import fit_floor_of_cameras

    arena_file = per[0].arena
    arena = load_arena(arena_file)
    if not arena.reference_markers:
        raise UsageError(f"{arena_file}: no reference_markers to calibrate the floor with")
    names = [Path(a.calib).stem for a in per]
    if len(set(names)) != len(names):
        raise UsageError(f"--calib: expected files of distinct names (a camera is named by its "
                         f"file), got {', '.join(a.calib for a in per)}")
    intr = {n: CameraCalibration.load(a.calib) for n, a in zip(names, per, strict=True)}
    truth = _synthetic_row(arena, len(per)) if per[0].synthetic else None
    ids = {m.marker_id for m in arena.reference_markers}
    corners = {}
    for k, (name, a) in enumerate(zip(names, per, strict=True)):
        images = (_synthetic_views(truth[k], arena, a.frames, seed=k) if truth is not None
                  else _images(a, limit=a.frames))
        if not images:
            raise UsageError(f"--calib {a.calib}: no images came from its source")
        h, w = images[0].shape[:2]
        if (w, h) != intr[name].image_size:
            raise UsageError(f"images are {w}x{h} but {a.calib} is for "
                             f"{intr[name].image_size[0]}x{intr[name].image_size[1]}")
        corners[name] = average_corners(images, ids)
        seen = sorted(set(corners[name]) & ids)
        if len(seen) < 2:
            raise UsageError(f"--calib {a.calib}: need at least 2 of the reference markers of "
                             f"{arena_file} in its view, saw: "
                             f"{', '.join(map(str, seen)) or 'none'}")
    fof = fit_floor_of_cameras(intr, arena, corners)
    print(fof.report())
    for k, (name, a) in enumerate(zip(names, per, strict=True)):
        fit = fof.fits[name]
        out = Path(a.out or a.calib)
        intr[name].with_pose(fit.rvec, fit.tvec, fit.rms_px).save(out)
        centre = intr[name].with_pose(fit.rvec, fit.tvec).centre
        off = ""
        if truth is not None:  # the dry run knows where the camera is
            mm = 1000 * float(np.linalg.norm(centre - truth[k].centre))
            off = f" ({mm:.1f} mm from the simulated camera)"
        print(f"camera {name} at ({centre[0]:.3f}, {centre[1]:.3f}, {centre[2]:.3f}) m{off}; "
              f"wrote {out}")
    return 0


def _synthetic_row(arena: ArenaConfig, n: int) -> list[CameraCalibration]:
    """The dry run's cameras in a row over `arena` (what `fly --dry-run --cameras N` flies)."""
    from nxtform.vision.fusion_floor import row_of_cameras

    return row_of_cameras(arena, n)


def _synthetic_views(calib: CameraCalibration, arena: ArenaConfig, frames: int, seed: int
                     ) -> list[np.ndarray]:
    """Frames of the floor as the simulator draws it for a camera at `calib`."""
    from hw_mock.camera import SyntheticCamera
    from nxtform.config import mock_fleet

    cam = SyntheticCamera(calib, mock_fleet(1), arena, seed=seed)
    away = np.array([[arena.centre[0], arena.centre[1], 0.0]])
    return [cam.render(away, i / 30)[0] for i in range(frames)]


MOTORS_HEADER = """\
# Motor calibration, per robot and motor: wheel speed (deg/s) = gain_dps_per_power *
# (|power| - deadband_power) above the deadband. `nxtform calibrate motors` rewrites this file
# (it keeps the entries of robots it did not calibrate); see docs/calibration.md.
"""


def _plan(args: argparse.Namespace) -> SweepPlan:
    try:
        powers = tuple(int(x) for x in str(args.powers).split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--powers: expected whole numbers 1..100 separated by commas, got "
                         f"{args.powers!r}") from None
    try:
        return SweepPlan(powers, args.hold, args.settle)
    except ValueError as exc:
        raise UsageError(f"--powers/--hold/--settle: {exc}") from None


def _select(fleet: FleetConfig, robots: str | None) -> FleetConfig:
    """The robots named by --robots (all when None), in the order given."""
    if robots is None:
        return fleet
    names = [x.strip() for x in robots.split(",") if x.strip()]
    unknown = [x for x in names if x not in fleet.names()]
    if unknown or not names:
        raise UsageError(f"--robots: unknown robot {', '.join(unknown) or repr(robots)} "
                         f"(the fleet {fleet.source} has {', '.join(fleet.names())})")
    if len(set(names)) != len(names):
        raise UsageError(f"--robots: a robot is named twice in {robots!r}")
    return FleetConfig(tuple(fleet.by_name(x) for x in names), fleet.source)


def write_motors(out: Path, names: list[str], cal: MotorCalibration) -> list[str]:
    """Write the calibration of `names` to `out`, keeping its other robots' entries (if it
    reads); returns the names kept. Written to a temporary file first, then moved in place."""
    import os

    import yaml

    kept: list[str] = []
    gain, dead = cal.gain_dps_per_power, cal.deadband_power
    if out.exists():
        try:
            raw = yaml.safe_load(out.read_text(encoding="utf-8")) or {}
            others = [k for k in (raw.get("motors") or {}) if k not in names]
            if others:
                old = MotorCalibration.load(out, others)
                gain = np.vstack([old.gain_dps_per_power, gain])
                dead = np.vstack([old.deadband_power, dead])
                kept = others
        except (ConfigError, yaml.YAMLError, AttributeError, OSError) as exc:
            print(f"nxtform calibrate motors: {out}: other robots' entries not kept: {exc}",
                  file=sys.stderr)
            kept = []
            gain, dead = cal.gain_dps_per_power, cal.deadband_power
    tmp = out.with_name(out.name + ".tmp")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        MotorCalibration(gain, dead).save(tmp, kept + names)
        tmp.write_text(MOTORS_HEADER + tmp.read_text(encoding="utf-8"), encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        raise UsageError(f"{out}: cannot write ({exc.strerror or exc})") from None
    return kept


def _hidden_report(names: list[str], cal: MotorCalibration, hidden: tuple[Array, Array]
                   ) -> str:
    """Fitted against the dry run's hidden parameters, per motor, with the worst errors."""
    g_true, d_true = hidden
    g_err = cal.gain_dps_per_power / g_true - 1
    d_err = cal.deadband_power - d_true
    lines = ["dry run: fitted vs hidden (hw_mock world)"]
    for i, name in enumerate(names):
        for j, side in enumerate(("left", "right")):
            lines.append(
                f"  {name:8} {side:5} gain {cal.gain_dps_per_power[i, j]:7.3f} vs "
                f"{g_true[i, j]:7.3f} ({100 * g_err[i, j]:+5.2f} %)   deadband "
                f"{cal.deadband_power[i, j]:6.2f} vs {d_true[i, j]:6.2f} ({d_err[i, j]:+5.2f})")
    d_rel = 100 * np.nanmax(np.abs(d_err) / np.where(d_true > 0, d_true, np.nan), initial=0)
    lines.append(f"  worst: gain {100 * np.abs(g_err).max():.2f} %, deadband "
                 f"{np.abs(d_err).max():.2f} power units ({d_rel:.1f} %)")
    return "\n".join(lines)


def dry_run_starts(fleet: FleetConfig, arena: ArenaConfig, plan: SweepPlan) -> Array:
    """Start poses for the dry run: rows across the arena, heading +y, room for the top level."""
    n = len(fleet.robots)
    top = max(plan.powers)
    radius = max(r.radius_m for r in fleet.robots)
    ahead = max(plan.travel_m(top, r.wheel_radius_m) for r in fleet.robots)
    back = max(plan.back_m(top, r.wheel_radius_m) for r in fleet.robots)
    travel = ahead + back
    dx = max(0.5, 2 * radius + 2 * MARGIN_M + 0.05)
    dy = travel + 2 * radius + 3 * MARGIN_M
    width, height = arena.size
    per_row = max(1, int((width - 2 * (radius + MARGIN_M)) // dx) + 1)
    rows = math.ceil(n / per_row)
    if (rows - 1) * dy + travel + 2 * (radius + MARGIN_M) > height:
        raise CalibrationError(f"{n} robots do not fit the arena for a sweep up to power {top}")
    cx, cy = arena.centre
    y0 = cy - ((rows - 1) * dy + travel) / 2 + back
    out = np.zeros((n, 3))
    for k in range(n):
        row, col = divmod(k, per_row)
        in_row = min(per_row, n - row * per_row)
        out[k] = (cx + (col - (in_row - 1) / 2) * dx, y0 + row * dy, math.pi / 2)
    return out


def dry_run_rig(fleet: FleetConfig, arena: ArenaConfig, camera: Path, plan: SweepPlan,
                seed: int) -> contextlib.AbstractContextManager[Rig]:
    """A held world process, started as `fly --dry-run --fast` starts one: a seeded world with
    the robots in rows (`dry_run_starts`), mock bricks on ptys reached by nxt-python, the
    synthetic camera's frames in shared memory, time moving only while the sweep waits for a
    frame (`nxtform.calibrate.held_rig`): the fit is the same however loaded the machine is."""
    from nxtform.calibrate.held_rig import held_world_rig

    return held_world_rig("calibrate motors", fleet, arena, dry_run_starts(fleet, arena, plan),
                          camera, plan, seed)


def _true_pose(ask: Callable[[dict], dict], name: str) -> str:
    """Where a dry run's world has robot `name` now (true pose), as a phrase."""
    now = int(ask({"cmd": "clock"})["t_ns"])
    truth = ask({"cmd": "truth", "t_from_ns": now - 200_000_000, "t_to_ns": now, "out": None})
    pose = truth.get("last_poses", {}).get(name)
    if pose is None:
        return "the world has no pose for it"
    x, y, th = pose
    return f"stands at ({x:.2f}, {y:.2f}) m, heading {math.degrees(th):.0f} deg"


def _hidden_motors(ask: Callable[[dict], dict]) -> tuple[Array, Array]:
    """The motor parameters the dry run's world drew: gain and deadband, (N, 2) each."""
    m = ask({"cmd": "status"})["motor_params"]
    return np.array(m["gain_dps_per_power"]), np.array(m["deadband_power"])


def run_motors(args: argparse.Namespace) -> int:
    """Sweep, measure, fit, write the YAML and the plot; 1 when the sweep or a fit fails."""
    from nxtform.calibrate.motor_fit import FitError, fit_fleet, plot_fits
    from nxtform.calibrate.motor_sweep import hardware_rig, measure, run_sweep

    if args.check:
        from nxtform.commands._calibrate_check import run_check_command

        return run_check_command(args)
    if args.write_fix or args.inject_wiring:
        raise UsageError("--write-fix and --inject-wiring: expected --check with them")
    plan = _plan(args)
    fleet = _select(load_fleet(args.fleet), args.robots)
    arena = load_arena(args.arena)
    calib = CameraCalibration.load(args.camera)
    out = Path(args.out)
    names = fleet.names()
    try:  # before the sweep, not after it
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create its folder ({exc.strerror})") from None

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr)

    try:
        if args.dry_run:
            rig_cm = dry_run_rig(fleet, arena, Path(args.camera), plan, args.seed)
        else:
            rig_cm = hardware_rig(fleet, calib, plan, args.camera_index)
        with rig_cm as rig:
            say(f"calibrating motors of {', '.join(names)}: powers {list(plan.powers)}, "
                f"{plan.duration_s:.0f} s" + (f" (dry run, seed {args.seed})" if args.dry_run
                                              else ""))
            ask = rig.ask
            data = run_sweep(rig.links, rig.source, rig.tracker, plan, arena, progress=say,
                             clock=rig.clock,
                             locate=None if ask is None else lambda name: _true_pose(ask, name))
            hidden = None if ask is None else _hidden_motors(ask)
        result = fit_fleet(measure(data, fleet))
    except (CalibrationError, FitError) as exc:
        print(f"nxtform calibrate motors: failed: {exc}", file=sys.stderr)
        return 1
    cal = result.calibration()
    print(result.report())
    if hidden is not None:
        print(_hidden_report(names, cal, hidden))
    kept = write_motors(out, names, cal)
    plot = out.with_suffix(".png")
    try:
        plot_fits(result, plot, "motor calibration" + (f" (dry run, seed {args.seed})"
                                                       if args.dry_run else ""))
    except Exception as exc:  # the plot is a convenience; the calibration is written
        print(f"nxtform calibrate motors: could not draw {plot}: {exc}", file=sys.stderr)
    print(f"wrote {out}" + (f" (kept {', '.join(kept)})" if kept else "") + f" and {plot}")
    return 0
