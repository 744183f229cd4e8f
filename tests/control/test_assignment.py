"""Slot assignment: optimal against brute force, robots lost, and the errors it must raise."""

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nxtform.control.assignment import assign_slots

coord = st.floats(-3.0, 3.0, allow_nan=False)
point = st.tuples(coord, coord)


def cost(positions, slots, assignment):
    return float(((positions - slots[assignment]) ** 2).sum())


@given(st.lists(point, min_size=1, max_size=5), st.lists(point, min_size=0, max_size=2),
       st.randoms(use_true_random=False))
def test_optimal_against_brute_force(robots, extra, rnd):
    p = np.array(robots)
    n = len(p)
    slots = [*robots]
    rnd.shuffle(slots)
    # Slots: the robots' own points shuffled and jittered, plus spare ones (M >= N).
    s = np.array(slots + extra) + np.array([[rnd.uniform(-0.5, 0.5), rnd.uniform(-0.5, 0.5)]
                                            for _ in range(n + len(extra))])
    got = assign_slots(p, s)
    assert got.shape == (n,) and got.dtype.kind == "i"
    assert len(set(got.tolist())) == n and got.min() >= 0 and got.max() < len(s)
    best = min(cost(p, s, np.array(perm)) for perm in itertools.permutations(range(len(s)), n))
    assert cost(p, s, got) <= best + 1e-9


def test_returns_the_permutation_that_maps_robots_onto_their_own_points():
    rng = np.random.default_rng(3)
    p = rng.uniform(-2, 2, (12, 2))
    perm = rng.permutation(12)
    slots = np.empty_like(p)
    slots[perm] = p  # robot i's point is slot perm[i]
    assert np.array_equal(assign_slots(p, slots), perm)


def test_lost_robots_leave_the_far_slots_empty():
    slots = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    # Two robots left, near slots 3 and 1: those are taken, 0 and 2 stay free.
    got = assign_slots(np.array([[2.9, 0.1], [1.1, -0.1]]), slots)
    assert got.tolist() == [3, 1]


def test_no_robots_gives_an_empty_assignment():
    got = assign_slots(np.zeros((0, 2)), np.zeros((3, 2)))
    assert got.shape == (0,)


def test_more_robots_than_slots_is_an_error():
    with pytest.raises(ValueError, match="3 robots but only 2 slots"):
        assign_slots(np.zeros((3, 2)), np.zeros((2, 2)))


@pytest.mark.parametrize(
    ("positions", "slots"),
    [(np.zeros((2, 3)), np.zeros((2, 2))), (np.zeros(2), np.zeros((2, 2))),
     (np.array([[np.nan, 0.0]]), np.zeros((1, 2)))],
)
def test_bad_inputs_are_errors(positions, slots):
    with pytest.raises(ValueError):
        assign_slots(positions, slots)
