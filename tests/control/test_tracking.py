"""The tracking law: convergence from random starts in the ideal world, and its singularities."""

import math

import numpy as np
import pytest
from hypothesis import Phase, example, given, settings
from hypothesis import strategies as st

from nxtform.control.formation import slot_states
from nxtform.control.reference import CirclePath, LinePath
from nxtform.control.tracking import PurePursuitController, VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.geometry import integrate_unicycle

DT = 0.01
WHEEL_MAX = 15.0  # rad/s, about a real NXT wheel at full power
TOL_M, TOL_RAD = 0.01, math.radians(1.0)

start = st.tuples(
    st.floats(0.0, 1.0), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi)
)


def converge_times(path, starts, ctrl, horizon_s=20.0):
    """Simulate each start tracking the path's target alone; time after which all errors stay
    below 1 cm / 1 degree (inf if not by the horizon)."""
    n = len(starts)
    t0 = path.state(0.0)
    pose = np.array(
        [[t0.x + r * math.cos(a), t0.y + r * math.sin(a), th] for r, a, th in starts]
    )
    bases = DriveBases(np.full(n, 0.028), np.full(n, 0.12))
    slots = np.zeros((n, 2))
    ok_since = np.full(n, np.nan)
    steps = int(horizon_s / DT)
    for k in range(steps + 1):
        t = k * DT
        # dt: the law as flown, integral action included (it must not slow convergence).
        out = ctrl.compute(pose, slot_states(path.state(t), slots), dt=DT)
        ok = (out.e_l < TOL_M) & (np.abs(out.e_theta) < TOL_RAD) & (np.abs(out.e_y) < TOL_M)
        ok_since = np.where(ok, np.where(np.isnan(ok_since), t, ok_since), np.nan)
        v, w, _ = bases.saturate(out.v, out.w, np.full(n, WHEEL_MAX))
        pose = integrate_unicycle(pose, v, w, DT)
    return np.where(np.isnan(ok_since), np.inf, ok_since)


# No shrinking in these slow simulations (a failure prints its example at once), and a fixed
# draw so CI runs the same 15 examples every time; sweeps of more starts are in the notes.
NO_SHRINK = settings(
    max_examples=15, phases=[Phase.explicit, Phase.reuse, Phase.generate], derandomize=True
)


@pytest.mark.slow
@NO_SHRINK
@given(st.lists(start, min_size=8, max_size=8))
# Found by hypothesis: a robot a metre ahead of the target and inside the circle.
@example([(1.0, 1.0, 2.0)] * 8)
def test_converges_on_a_circle_from_within_one_metre(starts):
    times = converge_times(CirclePath((0.0, 0.0), 1.5, 0.12), starts, VectorFieldController())
    assert np.all(times <= 20.0), f"starts {starts} converged at {times}"


@pytest.mark.slow
@NO_SHRINK
@given(st.lists(start, min_size=8, max_size=8))
def test_converges_on_a_line_from_within_one_metre(starts):
    times = converge_times(LinePath((0.0, 0.0), 0.4, 0.12), starts, VectorFieldController())
    assert np.all(times <= 20.0), f"starts {starts} converged at {times}"


def _one(ctrl, pose, ref):
    return ctrl.compute(np.array([pose], dtype=float), np.array([ref], dtype=float))


def test_heading_across_line_of_sight_is_finite_and_turns_first():
    # cos q_c = 0: target straight to the left of a robot; the seed law would divide by zero.
    ctrl = VectorFieldController(speed_law="seed")
    out = _one(ctrl, [0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.1, 0.0])
    assert np.isfinite(out.v).all() and np.isfinite(out.w).all()
    assert abs(out.v[0]) <= 0.1 + ctrl.k_l * 0.5  # bounded, not 1/cos blow-up
    assert out.w[0] > 0  # turns toward the path on its left


def test_target_reached_phi_undefined():
    # e_l -> 0: the robot sits exactly on its target with its heading.
    for law in ("arc", "seed"):
        out = _one(VectorFieldController(speed_law=law), [1.0, 2.0, 0.5], [1.0, 2.0, 0.5, 0.1, 0.2])
        assert np.isfinite(out.v).all() and np.isfinite(out.w).all()
        assert math.isclose(out.v[0], 0.1, rel_tol=1e-6)
        assert math.isclose(out.w[0], 0.2, rel_tol=1e-6)


def test_at_centre_of_rotation():
    # r_c -> 0: robot on the centre of the target's circle.
    out = _one(VectorFieldController(), [0.0, 0.0, 0.0], [0.0, -0.5, 0.0, 0.1, 0.2])
    assert np.isfinite(out.v).all() and np.isfinite(out.w).all()


def test_straight_line_and_standing_target():
    ctrl = VectorFieldController()
    # w_t = 0: line field; robot left of the line turns right (negative w).
    out = _one(ctrl, [0.0, 0.3, 0.0], [0.0, 0.0, 0.0, 0.1, 0.0])
    assert out.w[0] < 0
    # v_t = 0, w_t = 0 (sgn(0)): standing target ahead; robot drives toward it.
    out = _one(ctrl, [-0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0])
    assert out.v[0] > 0 and abs(out.w[0]) < 1e-9
    # v_t = 0, w_t != 0: target spinning on the spot; still finite.
    out = _one(ctrl, [-0.5, 0.1, 0.0], [0.0, 0.0, 0.0, 0.0, 0.5])
    assert np.isfinite(out.v).all() and np.isfinite(out.w).all()


def test_robot_past_a_standing_target_backs_up_to_it():
    # End of a waypoint path: target stopped; a robot 20 cm past it must come back.
    ctrl = VectorFieldController()
    pose = np.array([[0.2, 0.0, 0.0]])
    ref = np.array([[0.0, 0.0, 0.0, 0.0, 0.0]])
    for _ in range(1500):
        out = ctrl.compute(pose, ref)
        pose = integrate_unicycle(pose, out.v, out.w, DT)
    assert out.e_l[0] < 0.01


def test_reversing_target_is_followed_backwards():
    ctrl = VectorFieldController()
    # Target moving backwards along -x with heading 0; robot behind it in travel (at +x).
    out = _one(ctrl, [0.5, 0.0, 0.0], [0.0, 0.0, 0.0, -0.1, 0.0])
    assert out.v[0] < 0


def test_pure_pursuit_baseline_follows_its_slot():
    # The baseline aims ahead of the slot, so it keeps a bias; it must still stay near it.
    path = CirclePath((0.0, 0.0), 1.5, 0.12)
    ctrl = PurePursuitController()
    pose = np.array([[0.2, -1.3, 0.3]])
    slots = np.zeros((1, 2))
    bases = DriveBases(np.full(1, 0.028), np.full(1, 0.12))
    errors = []
    for k in range(3000):
        ref = slot_states(path.state(k * DT), slots)
        out = ctrl.compute(pose, ref)
        errors.append(out.e_l[0])
        v, w, _ = bases.saturate(out.v, out.w, np.full(1, WHEEL_MAX))
        pose = integrate_unicycle(pose, v, w, DT)
    assert max(errors[2000:]) < 0.15
