"""A waypoint path's look-ahead samples (`WaypointPath.poses`, what `freespace.target_samples`
reads) are its states' x, y and theta bit for bit, as Python floats, for times given as
Python or numpy floats, before the start, on legs and arcs, past the end and looped."""

import math

import numpy as np
import pytest

from nxtform.control.freespace import target_samples
from nxtform.control.reference import WaypointPath


@pytest.mark.parametrize("loop", [False, True])
def test_poses_are_the_states_own(loop):
    rng = np.random.default_rng(5)
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6), (0.4, 2.6)], 0.12, loop=loop)
    times = np.concatenate([rng.uniform(-5.0, 2.5 * path.length / path.speed, 400),
                            [0.0, -0.0, path.length / path.speed, math.nan]])
    states = [path.state(t) for t in times]  # numpy floats
    rows = [(s.x, s.y, s.theta) for s in states]
    assert all(type(v) is float for s in states for v in (s.x, s.y, s.theta, s.v, s.w))
    got = path.poses(times.tolist())
    assert np.array_equal(np.array(got), np.array(rows), equal_nan=True)
    assert np.array_equal(target_samples(path, times), np.array(rows), equal_nan=True)
