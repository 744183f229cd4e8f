"""`nxtform calibrate motors --check`: the first-flight wiring check's command and report
(the drive: `nxtform.calibrate.first_flight`, the verdicts: `nxtform.calibrate.wiring`, the
rigs: `nxtform.calibrate.check_rigs`; `--inject-wiring` goes to the dry run's world as its
`--wiring` flag)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nxtform.calibrate.first_flight import CheckPlan, run_check
from nxtform.calibrate.motor_sweep import CalibrationError, SweepPlan
from nxtform.calibrate.wiring import Verdict, classify
from nxtform.cli import UsageError
from nxtform.config import ConfigError, load_arena, load_fleet
from nxtform.vision.calibration import CameraCalibration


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
    left = [v.name for v in verdicts if v.on_robot]
    if left:
        lines.append(f"not in any file, to fix on the robot: {', '.join(dict.fromkeys(left))} "
                     "(see above)")
    if not fixes:
        lines.append(f"nothing for {path} to fix")
    return lines


def run_check_command(args: argparse.Namespace) -> int:
    """The check: drive, classify, report one line per robot; 0 when every robot is ok, 1
    when one is not (or the check could not run), 2 for bad input."""
    from nxtform.calibrate.check_rigs import hardware_check_rig
    from nxtform.calibrate.held_rig import held_world_rig
    from nxtform.commands.calibrate import _select, dry_run_starts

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
            starts = dry_run_starts(fleet, arena, SweepPlan((plan.power,)))
            rig_cm = held_world_rig("calibrate motors --check", fleet, arena, starts,
                                    Path(args.camera), plan, args.seed, args.inject_wiring)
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
