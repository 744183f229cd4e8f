"""The first-flight check's classifier (`nxtform.calibrate.wiring`) on synthetic motions: a
robot built with a given mistake is driven (exact differential-drive kinematics: one wheel
alone turns it about the other) and its marker's poses before and after each run are what the
classifier gets."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nxtform.calibrate.wiring import Motion, Observation, classify

TRACK = 0.12
WHEEL = 0.09  # m a wheel travels in one run


def drive(start, left_m: float, right_m: float):
    """Exact pose after the wheels travel left_m, right_m (m) at a constant ratio."""
    x, y, th = start
    s, dth = (left_m + right_m) / 2, (right_m - left_m) / TRACK
    if abs(dth) < 1e-12:
        return (x + s * math.cos(th), y + s * math.sin(th), th)
    r = s / dth
    return (x + r * (math.sin(th + dth) - math.sin(th)),
            y - r * (math.cos(th + dth) - math.cos(th)), th + dth)


def observe(*, swapped=False, signs=(1, 1), dead=(False, False), yaw_deg=0.0, gains=(1, 1),
            heading=0.3, noise=0.0, seed=0, direction=1) -> Observation:
    """Drive a robot built so through the three runs; the marker reads heading + yaw."""
    rng = np.random.default_rng(seed)
    pose = (1.0, 2.0, heading)
    yaw = math.radians(yaw_deg)

    def marker(p):
        n = rng.normal(0, noise, 3) if noise else np.zeros(3)
        return (p[0] + n[0], p[1] + n[1], p[2] + yaw + n[2] / 10)

    runs = []
    for cmd in ((1, 0), (0, 1), (1, 1)):
        # the command of the fleet's left port reaches the right wheel when swapped
        port = (cmd[1], cmd[0]) if swapped else cmd
        # a dead port (fleet's left or right) drives nothing
        live = [0 if dead[1 if swapped else 0] else 1, 0 if dead[0 if swapped else 1] else 1]
        wheel = [port[k] * live[k] * signs[k] * gains[k] * WHEEL for k in (0, 1)]
        before = marker(pose)
        pose = drive(pose, *wheel)
        runs.append(Motion(before, marker(pose)))
    return Observation("r1", "B", "C", direction, TRACK, WHEEL, None, 1, *runs)


def test_a_robot_built_right_is_ok():
    v = classify(observe(noise=0.002, gains=(0.9, 1.1)))
    assert v.ok and v.line().startswith("r1: ok") and v.fleet_fix == {}
    assert abs(v.marker_yaw_deg) < 3


@pytest.mark.parametrize("heading", [0.0, 1.0, -2.5, 3.1])
def test_swapped_ports_are_named_and_fixed_in_the_fleet_file(heading):
    v = classify(observe(swapped=True, heading=heading, noise=0.002))
    assert v.swapped and not (v.reversed_left or v.reversed_right), v.findings
    assert v.fleet_fix == {"left_port": "C", "right_port": "B"}
    assert len(v.findings) == 1 and "ports swapped" in v.findings[0]


@pytest.mark.parametrize(("signs", "side"), [((-1, 1), "left"), ((1, -1), "right")])
def test_one_reversed_motor_is_named_with_an_instruction_not_a_file_fix(signs, side):
    v = classify(observe(signs=signs, noise=0.002))
    assert (v.reversed_left, v.reversed_right) == (side == "left", side == "right")
    assert not v.swapped and v.fleet_fix == {}
    assert len(v.findings) == 1 and v.findings[0].startswith(f"{side} motor reversed")
    assert "cannot say this" in v.findings[0]


@pytest.mark.parametrize("direction", [1, -1])
def test_both_reversed_flips_motor_direction(direction):
    v = classify(observe(signs=(-1, -1), noise=0.002, direction=direction))
    assert v.reversed_left and v.reversed_right and not v.swapped
    assert v.fleet_fix == {"motor_direction": -direction}
    assert abs(v.marker_yaw_deg) < 5  # not read as "swapped, marker turned round"


@pytest.mark.parametrize("yaw", [90, -90, 180, 45, -135])
def test_a_turned_marker_is_named_with_its_angle(yaw):
    v = classify(observe(yaw_deg=yaw, noise=0.002))
    err = (v.marker_yaw_deg - yaw + 180) % 360 - 180
    assert abs(err) < 3, v.marker_yaw_deg
    assert not (v.swapped or v.reversed_left or v.reversed_right)
    assert set(v.fleet_fix) == {"marker_yaw_deg"} and not v.on_robot
    fixed = float(v.fleet_fix["marker_yaw_deg"])  # type: ignore[arg-type]
    assert abs((fixed - yaw + 180) % 360 - 180) < 3 and -180 <= fixed <= 180
    assert len(v.findings) == 1
    if yaw == 180:
        assert v.findings[0].startswith("marker mounted turned round")
    else:
        assert f"turned {abs(v.marker_yaw_deg):.0f} deg" in v.findings[0]
        assert ("counter-clockwise from" in v.findings[0]) == (yaw > 0)


@pytest.mark.parametrize(("dead", "port"), [((True, False), "B"), ((False, True), "C")])
def test_a_dead_port_is_named(dead, port):
    v = classify(observe(dead=dead, noise=0.002))
    assert v.dead_ports == (port,)
    assert len(v.findings) == 1 and v.findings[0].startswith(f"port {port} (")
    assert "drives nothing" in v.findings[0]


def test_nothing_moves_and_no_link_and_unseen():
    v = classify(observe(dead=(True, True), noise=0.001))
    assert v.dead_ports == ("B", "C") and v.findings[0].startswith("does not move")
    o = observe()
    off = classify(Observation("r5", "B", "C", 1, TRACK, WHEEL, "FileNotFoundError: x"))
    assert off.no_link and "no link" in off.findings[0] and "FileNotFoundError" in off.findings[0]
    unseen = classify(Observation("r6", "B", "C", 1, TRACK, WHEEL, None, 6, o.left, None,
                                  o.both))
    assert unseen.unseen and "marker 6" in unseen.findings[0]


def test_mistakes_together():
    v = classify(observe(swapped=True, yaw_deg=90, noise=0.002))
    assert v.swapped and abs(v.marker_yaw_deg - 90) < 3 and len(v.findings) == 2
    v = classify(observe(swapped=True, signs=(1, -1), noise=0.002))
    assert v.swapped and v.reversed_right and not v.reversed_left, v.findings


def test_a_wheel_dragged_along_is_unclear_not_a_verdict():
    o = observe()
    # the left motor's run moved the robot straight ahead: both wheels went
    ahead = Motion(o.left.start, drive(o.left.start, WHEEL, WHEEL))
    v = classify(Observation("r1", "B", "C", 1, TRACK, WHEEL, None, 1, ahead, o.right, o.both))
    assert v.unclear and any(f.startswith("unclear") for f in v.findings)


def test_a_marker_angle_already_in_the_file_is_added_to():
    # The file says 30 deg and the tracker turned the heading back by it: 60 more are seen.
    o = dataclasses.replace(observe(yaw_deg=60, noise=0.002), marker_yaw_deg=30.0)
    v = classify(o)
    assert abs(float(v.fleet_fix["marker_yaw_deg"]) - 90) < 3, v.fleet_fix  # type: ignore[arg-type]
    assert "fix: marker_yaw_deg: 9" in v.findings[0]
