"""Integral action in the vector-field law: constant turn-rate and speed biases are rejected,
the integrators do not wind up, and they restart for robots that leave or change slot."""

import math

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from hw_mock.direct import DirectMotors, TruthSensor
from hw_mock.world import RobotBody, World
from nxtform.clocks import SimClock
from nxtform.control.formation import load_formations, slot_states
from nxtform.control.reference import CirclePath
from nxtform.control.tracking import PurePursuitController, VectorFieldController
from nxtform.drive.diffdrive import DriveBases, MotorCalibration
from nxtform.geometry import integrate_unicycle
from nxtform.runtime.flight import Flight, FlightParts
from nxtform.runtime.loop import FixedRateLoop
from nxtform.runtime.supervisor import Supervisor

DT = 1.0 / 30.0  # the loop's tick
WHEEL_MAX = 15.0  # rad/s
PATH = CirclePath((0.0, 0.0), 0.9, 0.12)
# Slots about the target (along, left): the dry run's wedge.
SLOTS = np.array([[0.0, 0.0], [-0.3, 0.3], [-0.3, -0.3], [-0.6, 0.6]])


def fly(ctrl, bias_w, gain_v, horizon_s, start=None, slots=SLOTS, plant=None):
    """A team of unicycles whose turn rate is off by bias_w (rad/s) and speed scaled by
    (1 + gain_v), tracking their slots; the slot errors (steps, N) and integrator states."""
    n = len(slots)
    bias_w, gain_v = np.broadcast_to(bias_w, n), np.broadcast_to(gain_v, n)
    pose = slot_states(PATH.state(0.0), slots)[:, :3] if start is None else start.copy()
    bases = DriveBases(np.full(n, 0.028), np.full(n, 0.12))
    errors, u_w = [], []
    for k in range(round(horizon_s / DT)):
        t = k * DT
        refs = slot_states(PATH.state(t), slots)
        errors.append(np.hypot(pose[:, 0] - refs[:, 0], pose[:, 1] - refs[:, 1]))
        out = ctrl.compute(pose, refs, dt=DT)
        v, w, _ = bases.saturate(out.v, out.w, np.full(n, WHEEL_MAX))
        v, w = v * (1.0 + gain_v), w + bias_w
        if plant is not None:
            v, w = plant(t, v, w)
        pose = integrate_unicycle(pose, v, w, DT)
        u_w.append(np.array(getattr(ctrl, "u_w", np.zeros(n))))
    return np.array(errors), np.array(u_w)


def steady(errors, from_s):
    return errors[int(from_s / DT):].max(axis=0)


def settle(errors, tol=0.02):
    """Per robot, the time after which its error stays within tol."""
    bad = errors > tol
    return np.array([DT * (np.nonzero(b)[0].max() + 1) if b.any() else 0.0 for b in bad.T])


def assert_no_overshoot(errors):
    """Once within 1 cm of its slot, no robot goes back out past 2 cm."""
    for e in errors.T:
        first = np.nonzero(e < 0.01)[0][0]
        assert e[first:].max() < 0.02


def test_constant_biases_are_rejected_only_with_integral_action():
    # About what a 5 % gain and 1.5-unit deadband error on one NXT motor give.
    bias_w, gain_v = np.array([0.08, -0.06, 0.05, -0.1]), np.array([-0.06, 0.05, 0.08, -0.04])
    with_i, _ = fly(VectorFieldController(), bias_w, gain_v, 40.0)
    without, _ = fly(VectorFieldController(integral=False), bias_w, gain_v, 40.0)
    # Proportional only: e_theta = b / k_theta, e_y ~ e_theta / k_r, s = v_t g / k_l.
    assert np.all(steady(without, 20.0) > 0.006), steady(without, 20.0)
    assert np.all(steady(with_i, 30.0) < 0.001), steady(with_i, 30.0)


# No shrinking (each example is a 40 s simulation) and a fixed draw, as in test_tracking.py.
@settings(max_examples=10, deadline=None, derandomize=True,
          phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(st.lists(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.15, 0.15)),
                min_size=4, max_size=4))
def test_any_bias_within_the_clamps_is_rejected(biases):
    bias_w, gain_v = np.array(biases).T
    errors, u_w = fly(VectorFieldController(), bias_w, gain_v, 40.0)
    assert np.all(steady(errors, 30.0) < 0.002), (biases, steady(errors, 30.0))
    # The turn-rate correction found is the bias, plus what the speed error does to the
    # field's feed-forward (dtheta_d/dt is computed from the commanded speed).
    assert np.allclose(u_w[-1], -bias_w, atol=0.03)


def test_far_start_leaves_no_wound_up_integrator():
    # Starts up to a metre off the slots, with biases: far away the integrators must stay at
    # zero (the field's own convergence rules), and the approach must not overshoot the slot.
    rng = np.random.default_rng(3)
    n = 8
    slots = np.repeat(SLOTS[:2], 4, axis=0)
    ref0 = slot_states(PATH.state(0.0), slots)
    r, a = rng.uniform(0.5, 1.0, n), rng.uniform(-math.pi, math.pi, n)
    start = np.column_stack([ref0[:, 0] + r * np.cos(a), ref0[:, 1] + r * np.sin(a),
                             rng.uniform(-math.pi, math.pi, n)])
    bias_w, gain_v = 0.08 * np.where(np.arange(n) % 2, 1, -1), 0.05
    with_i, u_w = fly(VectorFieldController(), bias_w, gain_v, 30.0, start, slots)
    without, _ = fly(VectorFieldController(integral=False), bias_w, gain_v, 30.0, start, slots)
    far = with_i > 0.3
    assert np.all(u_w[far] == 0.0)
    # Time to within 2 cm for good: no later than the proportional law's, give or take 1 s.
    assert np.all(settle(with_i) <= settle(without) + 1.0), (settle(with_i), settle(without))
    assert_no_overshoot(with_i)


def test_long_saturation_is_clamped_and_recovers():
    # A turn-rate bias of 0.8 rad/s, beyond the clamp (0.6), for 20 s: the correction sits at
    # the clamp and cannot cancel the bias; when the bias goes, the robot is back on its slot
    # with an overshoot bounded by the clamp, not after unwinding 20 s of integrated error.
    ctrl = VectorFieldController()

    def plant(t, v, w):
        return v, w + np.where(t < 20.0, 0.8, 0.0)

    errors, u_w = fly(ctrl, 0.0, 0.0, 50.0, plant=plant)
    assert np.all(np.abs(u_w) <= ctrl.i_w_max + 1e-12)
    assert np.allclose(u_w[int(19.0 / DT)], -ctrl.i_w_max)
    # While clamped, the rest of the bias (0.2 rad/s) holds e_y ~ 0.2 / (k_theta k_r) = 1.7 cm.
    assert np.all(errors[int(19.0 / DT)] < 0.02)
    # Released: the correction unwinds with the integrator's time constant; the error it
    # leaves is at most about i_w_max / (k_theta k_r) = 5 cm, and then goes.
    assert errors[int(20.0 / DT):].max() < 0.03
    assert np.all(steady(errors, 45.0) < 0.0005)


def test_stalled_robot_does_not_wind_up():
    # Wheels blocked for 10 s while the slot moves on: the robot is soon outside the gate, so
    # the integrators hold; released, it catches up like the proportional law does.
    def plant(t, v, w):
        stalled = 5.0 <= t < 15.0
        return v * (not stalled), w * (not stalled)

    with_i, u_w = fly(VectorFieldController(), 0.05, 0.05, 50.0, plant=plant)
    without, _ = fly(VectorFieldController(integral=False), 0.05, 0.05, 50.0, plant=plant)
    k0, k1 = int(5.0 / DT), int(15.0 / DT)
    assert np.all(np.abs(u_w[k1] - u_w[k0]) < 0.02)  # hardly moved while stalled
    assert np.all(settle(with_i[k1:]) <= settle(without[k1:]) + 1.0)
    assert_no_overshoot(with_i[k1:])
    assert np.all(steady(with_i, 40.0) < 0.001)


def test_without_dt_the_law_is_the_proportional_one():
    # One-off calls (no dt) advance no state: the same commands as integral=False.
    rng = np.random.default_rng(0)
    refs = slot_states(PATH.state(3.0), SLOTS)
    poses = refs[:, :3] + rng.normal(0, 0.02, (4, 3))
    a, b = VectorFieldController(), VectorFieldController(integral=False)
    for _ in range(3):
        oa, ob = a.compute(poses, refs), b.compute(poses, refs)
        assert np.array_equal(oa.v, ob.v) and np.array_equal(oa.w, ob.w)
    assert np.all(a.u_w == 0.0) and np.all(a.u_v == 0.0)


def test_reset_and_hold_act_on_the_masked_robots_only():
    ctrl = VectorFieldController()
    refs = slot_states(PATH.state(3.0), SLOTS)
    poses = refs[:, :3] + np.array([[0.01, 0.01, 0.05]] * 4)  # inside the gate
    for _ in range(90):  # past the dwell time
        ctrl.compute(poses, refs, dt=DT)
    u_w, u_v = ctrl.u_w.copy(), ctrl.u_v.copy()
    assert np.all(u_w != 0.0) and np.all(u_v != 0.0)
    # dt 0 holds a robot's state (not flown this tick, or its command was cut).
    ctrl.compute(poses, refs, dt=np.array([DT, 0.0, DT, 0.0]))
    assert ctrl.u_w[1] == u_w[1] and ctrl.u_w[3] == u_w[3]
    assert ctrl.u_w[0] != u_w[0] and ctrl.u_w[2] != u_w[2]
    kept = ctrl.u_w.copy()
    ctrl.reset(np.array([False, True, False, True]))
    assert np.array_equal(ctrl.u_w, [kept[0], 0.0, kept[2], 0.0])
    assert ctrl.u_v[1] == 0.0 and ctrl.u_v[3] == 0.0 and ctrl.u_v[0] != 0.0
    ctrl.reset()
    assert np.all(ctrl.u_w == 0.0) and np.all(ctrl.u_v == 0.0)
    PurePursuitController().reset(np.ones(4, bool))  # stateless: a no-op


def _flight(n=4, formation="wedge", seed=2, **parts_kw):
    formations = load_formations("configs/formations.yaml")
    path = CirclePath((2.0, 1.5), 0.9, 0.12)
    starts = slot_states(path.state(0.0), formations[formation].slots_for(n))[:, :3]
    world = World([RobotBody(f"r{i}") for i in range(n)], starts, seed=seed)
    clock = SimClock(0.0, on_advance=world.advance_to)
    sup = Supervisor(path, formations, formation, n)
    ctrl = VectorFieldController()
    parts = FlightParts(
        supervisor=sup, controller=ctrl, bases=DriveBases(np.full(n, 0.028), np.full(n, 0.12)),
        motors=MotorCalibration.nominal(n),
        source=TruthSensor(world, 0.001, 0.003, 0.05, seed=seed), sink=DirectMotors(world),
        **parts_kw,
    )
    flight = Flight(parts, [f"r{i}" for i in range(n)], 0.0)

    def run_until(t_end):
        FixedRateLoop(30.0, clock).run(flight.tick, t_end - clock.now())

    def tick():
        clock.sleep_until(clock.now() + DT)
        flight.tick(clock.now())

    return world, sup, ctrl, flight, run_until, tick


@pytest.mark.parametrize("reset_on_slot_change", [False, True])
def test_flight_resets_a_dropped_robot_and_on_request_a_moved_one(reset_on_slot_change):
    world, sup, ctrl, flight, run_until, tick = _flight(
        reset_law_on_slot_change=reset_on_slot_change)
    run_until(15.0)
    # The simulated motors' spread against the nominal calibration: biases to learn.
    assert np.all(np.abs(ctrl.u_w) > 1e-3)
    before = sup.offsets.copy()
    u_w = ctrl.u_w.copy()
    sup.switch("diamond")
    tick()
    moved = np.any(sup.offsets != before, axis=1)
    assert moved.any() and not moved.all()  # the leader keeps (0, 0)
    if reset_on_slot_change:
        assert np.all(ctrl.u_w[moved] == 0.0) and np.all(ctrl.u_v[moved] == 0.0)
    else:  # the estimate belongs to the robot: kept (and frozen while it is off its slot)
        assert np.allclose(ctrl.u_w[moved], u_w[moved], atol=0.01)
    assert np.allclose(ctrl.u_w[~moved], u_w[~moved], atol=0.01)
    # A robot out of the formation has no integrator state while it is out; the others keep
    # theirs.
    run_until(25.0)
    kept = ctrl.u_w.copy()
    world.set_enabled(1, False)
    run_until(30.0)
    assert not sup.present[1]
    assert ctrl.u_w[1] == 0.0 and ctrl.u_v[1] == 0.0
    if not reset_on_slot_change:  # (else the re-formed team's new slots restarted them)
        others = np.arange(4) != 1
        assert np.allclose(ctrl.u_w[others], kept[others], atol=0.05)
        assert np.all(ctrl.u_w[others] != 0.0)
    world.set_enabled(1, True)
    run_until(45.0)
    assert sup.present.all()
    assert flight.last_error.max() < 0.02
