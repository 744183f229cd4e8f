"""`nxtform calibrate motors --check`: the first-flight wiring check, its rigs and its report.

The dry run's world runs on held time (`--held`, as `fly --dry-run --fast`): this process
holds the world's clock and moves it only while it waits, for the bricks' replies while the
links connect and for the camera's frames during the runs, so that the check sees the same
motions however loaded the machine is. The world is reached only through its ptys, its frame
ring and its control socket; `--inject-wiring` is handed to it as its `--wiring` flag.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from nxtform.calibrate.first_flight import CheckPlan, run_check
from nxtform.calibrate.motor_sweep import CalibrationError, Rig, SweepPlan
from nxtform.calibrate.wiring import Verdict, classify
from nxtform.cli import UsageError
from nxtform.config import ArenaConfig, ConfigError, FleetConfig, load_arena, load_fleet
from nxtform.drive.nxt_link import DOWN, LinkSet, default_connector, devfile_connector
from nxtform.simlink.lockstep import LockstepClock
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.tracker import Tracker

# Held time while the links connect moves in steps this long, each once every link not yet up
# has its request at its brick or is waiting to retry (wall time for that: CONNECT_WAIT_S).
CONNECT_STEP_NS = 5_000_000
CONNECT_WAIT_S = 0.5
# How long the links get to come up (held time in a dry run, wall time on hardware); a link
# still down then is a robot with "no link".
CONNECT_S = 3.0
HARDWARE_CONNECT_S = 15.0


def _connect_held(ls: LockstepClock, links: LinkSet, t_end_ns: int) -> None:
    """Move held time on in short steps until every link is up or `t_end_ns` has come."""
    while ls.now_ns() < t_end_ns and not links.up_mask().all():
        wall_end = time.monotonic() + CONNECT_WAIT_S
        while time.monotonic() < wall_end:
            pending = ls.pending()
            if all(link.up or link.state == DOWN or pending.get(link.name, 0) > 0
                   for link in links):
                break
            time.sleep(0.0005)
        ls.sleep_until_ns(ls.now_ns() + CONNECT_STEP_NS)


@contextlib.contextmanager
def dry_check_rig(fleet: FleetConfig, arena: ArenaConfig, camera: Path, plan: CheckPlan,
                  seed: int, wiring: str) -> Iterator[Rig]:
    """A held world process with the robots in rows (as the motor sweep's dry run) and the
    mistakes of `wiring` built in; links connected on held time (those that cannot, within
    CONNECT_S of it, stay down); motors stopped and the clock handed back on the way out."""
    from nxtform.commands.calibrate import dry_run_starts
    from nxtform.scenario.wire import WorldScenario
    from nxtform.simlink.lockstep import LockstepFrames, world_clock_offset_ns
    from nxtform.simlink.world import held_world_args, start_world, stop_world, world_request
    from nxtform.vision.frame_bus import FrameBusReader

    starts = dry_run_starts(fleet, arena, SweepPlan((plan.power,), max(plan.hold_s, 0.7)))
    calib = CameraCalibration.load(camera)
    extra = [*held_world_args(), *(["--wiring", wiring] if wiring else [])]
    with tempfile.TemporaryDirectory(prefix="nxtform-check-") as tmp:
        try:
            proc, info = start_world(WorldScenario("calibrate motors --check", fleet, arena,
                                                   starts, seed), Path(tmp), camera,
                                     extra_args=extra)
        except RuntimeError as exc:  # its message ends with the world's last log lines
            raise CalibrationError(str(exc)) from None
        try:
            ls = LockstepClock(info.control, offset_ns=world_clock_offset_ns(info.control))
            frames = FrameBusReader(info.shm)
            t_taken = ls.take()
            links = LinkSet(plan.link(r, devfile_connector(info.bricks[r.brick.address]),
                                      ls.now_ns) for r in fleet.robots)
            ls.links = links
            links.pace_by_commands(True)
            try:
                links.start()
                _connect_held(ls, links, t_taken + int(CONNECT_S * 1e9))
                for link in links:
                    link.restart_schedule(ls.now_ns())
                yield Rig(links, LockstepFrames(frames, ls), Tracker(fleet, calib),
                          clock=ls.now, ask=lambda req: world_request(info, req, 2.0))
            finally:
                links.stop_all()
                with contextlib.suppress(Exception):  # the world takes it back by itself
                    ls.release()
                links.close_all()
                frames.close()
        finally:
            stop_world(proc)


@contextlib.contextmanager
def hardware_check_rig(fleet: FleetConfig, calib: CameraCalibration, plan: CheckPlan,
                       camera_index: int, fps: float = 30.0) -> Iterator[Rig]:
    """The lab: the camera device and each robot's brick as the fleet file names it; links that
    are not up within HARDWARE_CONNECT_S stay down (their robots get "no link")."""
    from nxtform.vision.camera import DeviceSettings, DeviceSource

    links = LinkSet(plan.link(r, default_connector(r), time.monotonic_ns)
                    for r in fleet.robots)
    width, height = calib.image_size
    try:
        source = DeviceSource(DeviceSettings(index=camera_index, width=width, height=height,
                                             fps=fps))
    except BaseException:
        links.close_all(0.2)
        raise
    try:
        links.start()
        t_end = time.monotonic() + HARDWARE_CONNECT_S
        while time.monotonic() < t_end and not links.up_mask().all():
            time.sleep(0.05)
        yield Rig(links, source, Tracker(fleet, calib))
    finally:
        links.close_all()
        source.close()


def _plan(args: argparse.Namespace) -> CheckPlan:
    try:
        return CheckPlan(args.check_power, args.check_hold)
    except ValueError as exc:
        raise UsageError(f"--check-power/--check-hold: {exc}") from None


def _write_fix(path: Path, verdicts: list[Verdict]) -> list[str]:
    """Write the fleet file's fixes; the lines that say what was written and what was not."""
    from nxtform.calibrate.fleet_edit import apply_fleet_fix

    fixes = {v.name: v.fleet_fix for v in verdicts if v.fleet_fix}
    lines = []
    if fixes:
        try:
            backup = apply_fleet_fix(path, fixes)
        except ConfigError as exc:
            raise UsageError(f"--write-fix: {exc}") from None
        for name, fix in fixes.items():
            keys = ", ".join(f"{k}: {val}" for k, val in fix.items())
            lines.append(f"wrote {path}: {name} {keys} (the old file is {backup})")
    left = [v.name for v in verdicts if not v.ok and not v.fleet_fix]
    left += [v.name for v in verdicts if v.fleet_fix and len(v.findings) > 1]
    if left:
        lines.append(f"not in any file, to fix on the robot: {', '.join(dict.fromkeys(left))} "
                     "(see above)")
    if not fixes:
        lines.append(f"nothing for {path} to fix")
    return lines


def run_check_command(args: argparse.Namespace) -> int:
    """The check: drive, classify, report one line per robot; 0 when every robot is ok, 1
    when one is not (or the check could not run), 2 for bad input."""
    from nxtform.commands.calibrate import _select

    if args.inject_wiring and not args.dry_run:
        raise UsageError("--inject-wiring: expected --dry-run with it (it builds the simulated "
                         "robots wrong)")
    plan = _plan(args)
    fleet = _select(load_fleet(args.fleet), args.robots)
    if args.inject_wiring:  # checked here, not only by the world: one line, exit 2
        from hw_mock.wiring import parse_wiring

        try:
            parse_wiring(args.inject_wiring, fleet.names())
        except ValueError as exc:
            raise UsageError(f"--inject-wiring: {exc}") from None
    arena = load_arena(args.arena)
    calib = CameraCalibration.load(args.camera)

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr)

    try:
        if args.dry_run:
            rig_cm = dry_check_rig(fleet, arena, Path(args.camera), plan, args.seed,
                                   args.inject_wiring)
        else:
            rig_cm = hardware_check_rig(fleet, calib, plan, args.camera_index)
        with rig_cm as rig:
            say(f"first-flight check of {', '.join(fleet.names())}: each robot's left motor, "
                f"right motor, then both, forward at power {plan.power} for {plan.hold_s:g} s"
                + (f" (dry run, seed {args.seed})" if args.dry_run else ""))
            observations = run_check(rig, fleet, plan, progress=say)
    except CalibrationError as exc:
        print(f"nxtform calibrate motors --check: failed: {exc}", file=sys.stderr)
        return 1
    verdicts = [classify(o) for o in observations]
    for v in verdicts:
        print(v.line())
    if args.write_fix:
        for line in _write_fix(Path(args.fleet), verdicts):
            print(line)
    bad = [v.name for v in verdicts if not v.ok]
    print(f"{len(verdicts) - len(bad)} of {len(verdicts)} robots ok"
          + (f"; to fix: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0
