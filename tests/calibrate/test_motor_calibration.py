"""`nxtform calibrate motors`: the fit, the sweep's room checks, the command's bad input, and a
dry run (hw_mock world, mock bricks over nxt-python, synthetic camera + tracker) that must
recover the world's hidden motor parameters."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hw_mock.brick import make_world
from nxtform.calibrate.motor_fit import FitError, fit_wheel, segment_motion, wheel_speeds_dps
from nxtform.calibrate.motor_sweep import (
    STRAIGHT,
    TURN,
    CalibrationError,
    SweepPlan,
    room_problems,
    run_sweep,
    segment_distance,
)
from nxtform.cli import main
from nxtform.commands.calibrate import dry_run_rig, dry_run_starts, write_motors
from nxtform.config import ArenaConfig, FleetConfig, load_arena, load_fleet
from nxtform.drive.diffdrive import DriveBase, MotorCalibration
from nxtform.geometry import integrate_unicycle

ROOT = Path(__file__).resolve().parents[2]
FLEET = ROOT / "configs/fleet.yaml"
ARENA = ROOT / "configs/arena.yaml"
CAMERA = ROOT / "calibration/camera.yaml"
SHIPPED = ROOT / "calibration/motors.yaml"


def calibrate(*args: str) -> int:
    return main(["calibrate", "motors", "--fleet", str(FLEET), "--arena", str(ARENA),
                 "--camera", str(CAMERA), *args])


# ------------------------------------------------------------------------------------ the fit


def test_fit_recovers_gain_and_deadband_and_skips_points_below_it():
    rng = np.random.default_rng(0)
    gain, dead = 10.4, 9.3
    powers = np.array([6, 9, 12, 16, 24, 35, 50, 70] * 2) * np.repeat([1, -1], 8)
    speeds = np.sign(powers) * np.maximum(np.abs(powers) - dead, 0) * gain
    speeds = speeds + rng.normal(0, 0.5, speeds.shape)
    fit = fit_wheel(powers, speeds)
    assert fit.gain_dps_per_power == pytest.approx(gain, rel=2e-3)
    assert fit.deadband_power == pytest.approx(dead, abs=0.05)
    assert fit.points_used == 12 and fit.points_total == 16  # 6 and 9 are under the deadband
    assert 0.2 < fit.rms_residual_dps < 1.0


def test_fit_leaves_out_a_spoilt_segment():
    powers = np.array([12, 16, 24, 35, 50, 70, -12, -16, -24, -35, -50, -70], dtype=float)
    speeds = np.sign(powers) * (np.abs(powers) - 7.0) * 11.5
    speeds[4] *= 0.7  # a robot held back for part of one segment
    fit = fit_wheel(powers, speeds)
    assert fit.outliers == 1 and fit.points_used == 11
    assert fit.gain_dps_per_power == pytest.approx(11.5, rel=1e-9)
    assert fit.deadband_power == pytest.approx(7.0, abs=1e-9)


def test_fit_refuses_a_motor_turning_backwards_and_too_few_levels():
    powers = np.array([20, 30, 40, -20, -30, -40])
    with pytest.raises(FitError, match="robot r1 left motor turns against its power"):
        fit_wheel(powers, -11.0 * (np.abs(powers) - 8) * np.sign(powers),
                  what="robot r1 left motor")
    with pytest.raises(FitError, match="1 power level"):
        fit_wheel([5, 7, 30, -30], [0.0, 0.0, 240.0, -240.0])


def test_segment_motion_measures_along_an_arc_not_its_chord():
    base = DriveBase(0.028, 0.12)
    left, right = math.radians(300.0), math.radians(700.0)  # a tight arc: 0.37 m radius
    v, w = base.body_velocity(left, right)
    t = np.arange(0, 0.8, 1 / 30)
    poses = [np.array([[1.0, 1.0, 0.3]])]
    for _ in t[1:]:
        poses.append(integrate_unicycle(poses[-1], np.array([v]), np.array([w]), 1 / 30))
    p = np.concatenate(poses)
    p[:, 2] = (p[:, 2] + np.pi) % (2 * np.pi) - np.pi  # wrapped, as the tracker gives it
    m = segment_motion(t, p)
    assert m.v_mps == pytest.approx(v, rel=1e-6) and m.w_rad_s == pytest.approx(w, rel=1e-6)
    assert wheel_speeds_dps(m, base) == pytest.approx((300.0, 700.0), rel=1e-6)
    chord = np.hypot(*(p[-1, :2] - p[0, :2])) / (t[-1] - t[0])
    assert chord < 0.99 * v  # what a straight-line fit of x, y would have measured


# ------------------------------------------------------------------------------------ the room


def test_segment_distance():
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    assert segment_distance(a, b, np.array([0.5, -1.0]), np.array([0.5, 1.0])) == 0.0
    assert segment_distance(a, b, np.array([2.0, 1.0]), np.array([3.0, 1.0])) == \
        pytest.approx(math.sqrt(2))
    assert segment_distance(a, b, np.array([0.2, 0.3]), np.array([0.8, 0.3])) == \
        pytest.approx(0.3)


def test_room_checks_the_arena_and_the_other_robots():
    fleet = FleetConfig(load_fleet(FLEET).robots[:2])
    arena = load_arena(ARENA)
    plan = SweepPlan((10, 70))
    apart = np.array([[1.5, 1.2, math.pi / 2], [2.0, 1.2, math.pi / 2]])
    assert room_problems(apart, fleet, arena, plan, 70) == []
    facing = np.array([[1.5, 1.5, 0.0], [2.3, 1.5, math.pi]])
    assert room_problems(facing, fleet, arena, plan, 10) == []  # 10 covers a few cm only
    (msg,) = room_problems(facing, fleet, arena, plan, 70)
    assert msg.startswith("robots r1 at (1.50, 1.50) heading 0 deg and r2 at (2.30, 1.50) "
                          "heading 180 deg would come within")
    edge = np.array([[1.5, 2.7, math.pi / 2], [2.0, 1.2, math.pi / 2]])
    (msg,) = room_problems(edge, fleet, arena, plan, 70)
    assert msg.startswith("robot r1 at (1.50, 2.70) needs") and "inside the arena" in msg
    behind = np.array([[1.5, 0.2, math.pi / 2], [2.0, 1.2, math.pi / 2]])  # may back out
    assert room_problems(behind, fleet, arena, plan, 10) == []
    (msg,) = room_problems(behind, fleet, arena, plan, 70)
    assert msg.startswith("robot r1 at (1.50, 0.20) needs")


def test_dry_run_starts_leave_room_for_the_whole_fleet():
    fleet, arena = load_fleet(FLEET), load_arena(ARENA)
    plan = SweepPlan()
    starts = dry_run_starts(fleet, arena, plan)
    assert room_problems(starts, fleet, arena, plan, max(plan.powers)) == []
    tiny = ArenaConfig(0.0, 0.0, 1.0, 0.5)
    with pytest.raises(CalibrationError, match="do not fit the arena"):
        dry_run_starts(fleet, tiny, plan)


def test_plan_segments_and_lease():
    plan = SweepPlan((20, 10), hold_s=1.2, settle_s=0.5)
    assert plan.powers == (10, 20)
    segs = plan.segments()
    assert [(s.kind, s.left, s.right) for s in segs[:4]] == [
        (STRAIGHT, 10, 10), (STRAIGHT, -10, -10), (TURN, -10, 10), (TURN, 10, -10)]
    assert plan.duration_s == pytest.approx(9.6)
    assert plan.lease_s > plan.hold_s
    # The lease of one command must outlast the hold for any motor up to 13 deg/s per power.
    robot = load_fleet(FLEET).robots[0]
    link = plan.link(robot, lambda: None)  # type: ignore[arg-type, return-value]
    try:
        for p in (10, 70):
            assert link.lease_model.degrees(p, link.lease_s) >= 13.0 * p * plan.hold_s
    finally:
        link.close(0.1)
    for bad in (dict(powers=()), dict(powers=(0, 10)), dict(powers=(10, 10)),
                dict(powers=(10,), hold_s=0.5, settle_s=0.4)):
        with pytest.raises(ValueError):
            SweepPlan(**bad)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------ files


def test_shipped_calibration_is_nominal_for_the_fleet_and_says_who_rewrites_it():
    names = load_fleet(FLEET).names()
    assert len(names) == 6
    cal = MotorCalibration.load(SHIPPED, names)
    assert np.all(cal.gain_dps_per_power == 11.0) and np.all(cal.deadband_power == 8.0)
    header = [ln for ln in SHIPPED.read_text().splitlines() if ln.startswith("#")]
    assert any("`nxtform calibrate motors`" in ln and "rewrites" in ln for ln in header)


def test_write_keeps_other_robots_and_survives_a_broken_file(tmp_path, capsys):
    out = tmp_path / "motors.yaml"
    shutil.copy(SHIPPED, out)
    new = MotorCalibration(np.array([[12.0, 10.0]]), np.array([[6.0, 9.0]]))
    kept = write_motors(out, ["r2"], new)
    assert kept == ["r1", "r3", "r4", "r5", "r6"]
    cal = MotorCalibration.load(out, ["r1", "r2", "r6"])
    assert cal.gain_dps_per_power.tolist() == [[11.0, 11.0], [12.0, 10.0], [11.0, 11.0]]
    assert cal.deadband_power[1].tolist() == [6.0, 9.0]
    assert out.read_text().startswith("# Motor calibration")
    out.write_text("motors: [not, a, mapping\n")
    assert write_motors(out, ["r2"], new) == []
    assert "other robots' entries not kept" in capsys.readouterr().err
    assert MotorCalibration.load(out, ["r2"]).gain_dps_per_power.tolist() == [[12.0, 10.0]]


# ------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robots", "r1,r9"], "--robots: unknown robot r9"),
        (["--powers", "10,x"], "--powers: expected whole numbers 1..100"),
        (["--powers", "10,120"], "--powers/--hold/--settle: powers: expected whole numbers"),
        (["--hold", "0.5"], "at least 0.3 s of hold left to measure"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, capsys, args, message):
    out = tmp_path / "motors.yaml"
    code = calibrate("--dry-run", "--out", str(out), *args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("content", [None, "robots: [{name: r1\n", "robots: []\n"])
def test_unreadable_fleet_one_line_exit_2(tmp_path, capsys, content):
    fleet = tmp_path / "fleet.yaml"
    if content is not None:
        fleet.write_text(content)
    out = tmp_path / "motors.yaml"
    code = main(["calibrate", "motors", "--dry-run", "--fleet", str(fleet), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"nxtform calibrate: error: {fleet}"), err
    assert not out.exists()


def test_without_dry_run_mock_bricks_are_a_clear_error(tmp_path, capsys):
    out = tmp_path / "motors.yaml"
    code = calibrate("--robots", "r2", "--out", str(out))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "robot r2: brick 'mock:r2' is a mock brick" in err[0], err
    assert "--dry-run" in err[0] and not out.exists()


def test_arena_too_small_fails_with_one_line_and_writes_nothing(tmp_path, capsys):
    arena = tmp_path / "arena.yaml"
    arena.write_text("bounds: {min: [0, 0], max: [1.0, 0.6]}\n")
    out = tmp_path / "motors.yaml"
    code = main(["calibrate", "motors", "--dry-run", "--fleet", str(FLEET), "--arena",
                 str(arena), "--camera", str(CAMERA), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err == ["nxtform calibrate motors: failed: 6 robots do not fit the arena for a sweep "
                   "up to power 70"]
    assert not out.exists()


# ------------------------------------------------------------------------------------ dry runs


class CutShort:
    """A frame source that raises KeyboardInterrupt (a Ctrl-C) once every motor of the world
    is driving, as the world's status says: in the middle of the first straight segment."""

    def __init__(self, source, ask) -> None:
        self.source, self.ask = source, ask
        self.power_at_cut: list | None = None

    def read(self, timeout_s: float = 1.0):
        status = self.ask({"cmd": "status"})
        if all(all(motors) for motors in status["driving"]):
            self.power_at_cut = status["power"]
            raise KeyboardInterrupt
        return self.source.read(timeout_s)

    def close(self) -> None:
        self.source.close()


@pytest.mark.slow
def test_motors_stop_when_the_sweep_is_cut_short():
    """The dry run's world process, cut mid-segment: its bricks apply the brakes and the
    robots stand still (true poses from the world over the last 0.2 s of held time)."""
    fleet = FleetConfig(load_fleet(FLEET).robots[:2])
    arena = load_arena(ARENA)
    plan = SweepPlan((30, 40))
    with dry_run_rig(fleet, arena, CAMERA, plan, seed=2) as rig:
        source = CutShort(rig.source, rig.ask)
        with pytest.raises(KeyboardInterrupt):
            run_sweep(rig.links, source, rig.tracker, plan, arena, clock=rig.clock)
        t_cut = rig.clock()
        while rig.clock() < t_cut + 0.5:  # held time moves as frames are read: the brakes'
            rig.source.read(2.0)  # Bluetooth latency, then 0.2 s of standing still
        status = rig.ask({"cmd": "status"})
        now = status["t_ns"]
        a = rig.ask({"cmd": "truth", "t_from_ns": now - 400_000_000,
                     "t_to_ns": now - 200_000_000, "out": None})["last_poses"]
        b = rig.ask({"cmd": "truth", "t_from_ns": now - 200_000_000, "t_to_ns": now,
                     "out": None})["last_poses"]
    assert source.power_at_cut is not None  # it was cut while driving, not at the end
    assert all(p == [0.0, 0.0] for p in status["power"]), status["power"]
    moved = [math.hypot(b[n][0] - a[n][0], b[n][1] - a[n][1]) for n in fleet.names()]
    assert max(moved) < 1e-3, moved


@pytest.mark.slow
def test_dry_run_recovers_hidden_motor_parameters(tmp_path, capsys):
    """Three robots of seed 3 (deadbands 5.0 to 13.0) through six levels: gain and deadband
    of every motor within 5 % of the world's hidden ones; others' entries in the file kept."""
    names = ["r1", "r2", "r3"]
    seed = 3
    out = tmp_path / "cal" / "motors.yaml"
    out.parent.mkdir()
    shutil.copy(SHIPPED, out)
    code = calibrate("--dry-run", "--robots", ",".join(names), "--seed", str(seed),
                     "--powers", "10,14,20,30,45,70", "--output", str(out))
    captured = capsys.readouterr()
    assert code == 0, captured.err
    fleet = FleetConfig(tuple(load_fleet(FLEET).by_name(n) for n in names))
    hidden = make_world(fleet, seed=seed).hidden  # the same seed draws the same motors
    cal = MotorCalibration.load(out, names)
    gain_err = np.abs(cal.gain_dps_per_power / hidden.gain_dps_per_power - 1)
    dead_err = np.abs(cal.deadband_power / hidden.deadband_power - 1)
    assert gain_err.max() < 0.05, (cal.gain_dps_per_power, hidden.gain_dps_per_power)
    assert dead_err.max() < 0.05, (cal.deadband_power, hidden.deadband_power)
    assert hidden.deadband_power.max() > 10  # the sweep spans a deadband above its lowest level
    others = MotorCalibration.load(out, ["r4", "r5", "r6"])
    assert np.all(others.gain_dps_per_power == 11.0)
    png = out.with_suffix(".png")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "worst: gain" in captured.out and f"wrote {out}" in captured.out
    print(f"\ndry run: gain error max {100 * gain_err.max():.2f} %, deadband "
          f"error max {100 * dead_err.max():.2f} %")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_readme_dry_run_calibrates_the_whole_fleet(tmp_path, capsys, seed):
    """`nxtform calibrate motors --dry-run` as the README gives it (the whole fleet, the default
    powers): every robot is seen before the sweep starts, and every motor is fitted."""
    out = tmp_path / "motors.yaml"
    code = calibrate("--dry-run", "--seed", str(seed), "--quiet", "--out", str(out))
    captured = capsys.readouterr()
    assert code == 0, captured.err
    names = load_fleet(FLEET).names()
    cal = MotorCalibration.load(out, names)
    hidden = make_world(load_fleet(FLEET), seed=seed).hidden
    gain_err = np.abs(cal.gain_dps_per_power / hidden.gain_dps_per_power - 1)
    assert gain_err.max() < 0.05, (cal.gain_dps_per_power, hidden.gain_dps_per_power)
