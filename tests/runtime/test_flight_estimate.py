"""What a tick flies on for a robot the camera does not see: its last sighting carried on to the
reading's capture time under the commands recorded since, tick after tick, not the sighting
itself predicted from this capture (which dropped the motion between the two: a lost robot was
avoided up to 5 cm behind where it stopped, hard sweep mission 113)."""

from __future__ import annotations

import numpy as np
import pytest

from nxtform.control.predict import CommandPredictor
from nxtform.reading import PoseReading
from nxtform.runtime.flight import Flight


def _flight(n: int) -> Flight:
    f = Flight.__new__(Flight)  # the estimate alone: no parts, no files
    f.n, f.predictor = n, CommandPredictor(n)
    f.estimate = f.estimate_at = None
    return f


def test_a_robot_not_seen_is_carried_on_under_its_commands_from_its_own_capture():
    f = _flight(2)
    start = np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    est = f._estimate(PoseReading(start.copy(), 10.0, np.array([True, True])))
    assert np.array_equal(est, start)
    # both drive along +x at 0.3 m/s from t = 10.0 (as the command acts)
    f.predictor.record(10.0, np.array([0.3, 0.3]), np.zeros(2))
    moved = start + np.array([[0.03, 0, 0], [0.03, 0, 0]])
    # at 10.1 robot 1 is seen where it went; robot 2 is not seen
    est = f._estimate(PoseReading(moved.copy(), 10.1, np.array([True, False])))
    assert est[0] == pytest.approx(moved[0]) and est[1] == pytest.approx(moved[1])
    assert f.estimate_at.tolist() == [10.1, 10.1]
    # its command goes to 0 at 10.15 (it was lost): it is carried 0.015 m more, then stands
    f.predictor.record(10.15, np.array([0.3, 0.0]), np.zeros(2))
    for t in (10.2, 10.3):
        est = f._estimate(PoseReading(np.zeros((2, 3)), t, np.array([False, False])))
        assert est[1] == pytest.approx([2.045, 1.0, 0.0])
        assert est[0] == pytest.approx([1.0 + 0.3 * (t - 10.0), 1.0, 0.0])
    # seen again: measured, as it is
    est = f._estimate(PoseReading(np.array([[1.1, 1.0, 0.0], [2.04, 1.01, 0.0]]), 10.4,
                                  np.array([True, True])))
    assert est[1] == pytest.approx([2.04, 1.01, 0.0])


def test_a_stale_reading_moves_nobody():
    f = _flight(1)
    f._estimate(PoseReading(np.array([[0.5, 0.5, 0.0]]), 3.0, np.array([True])))
    f.predictor.record(3.0, np.array([0.2]), np.zeros(1))
    est = f._estimate(PoseReading(np.zeros((1, 3)), 3.0, np.array([False])))  # the same frame
    assert est[0] == pytest.approx([0.5, 0.5, 0.0])
