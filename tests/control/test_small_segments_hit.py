"""The routes' wall test for a few segments (Python floats, `route._small_segments_hit`) gives
the numpy slab test's verdicts, on random segments with the edge cases mixed in: segments
parallel to a slab (inside it and not), of zero length, starting or ending on a box's edge,
with a NaN end."""

import numpy as np
import pytest

from nxtform.control import route

# the corridor arena's walls, grown by a robot's radius, and a closing post's box
BOXES = np.array([[2.31, -0.09, 2.89, 1.29], [2.31, 1.71, 2.89, 3.09],
                  [1.98, 1.57, 2.49, 1.91]])


def numpy_verdicts(starts: np.ndarray, ends: np.ndarray, rects: np.ndarray,
                   monkeypatch: pytest.MonkeyPatch) -> np.ndarray:
    """`segments_hit` with the small path turned off."""
    with monkeypatch.context() as m:
        m.setattr(route, "SMALL_PAIRS", -1)
        return route.segments_hit(starts, ends, rects)


def random_segments(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n segments about the boxes, one edge case of six for the whole draw."""
    starts = rng.uniform(1.5, 3.5, (n, 2))
    ends = rng.uniform(1.5, 3.5, (n, 2))
    kind = rng.integers(0, 6)
    if kind == 1:  # vertical: parallel to the x slabs
        ends[:, 0] = starts[:, 0]
    elif kind == 2:  # zero length
        ends = starts.copy()
    elif kind == 3:  # on a box's edge, along it
        starts[:, 1] = BOXES[0, 3]
        ends[:, 1] = BOXES[0, 3]
    elif kind == 4:  # from or to a box's corner
        starts[0] = BOXES[2, :2]
        ends[-1] = BOXES[1, 2:]
    elif kind == 5:  # a robot not seen yet
        ends[0, 0] = np.nan
    return starts, ends


@pytest.mark.parametrize("seed", range(4))
def test_small_segments_hit_equals_the_numpy_slab_test(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    for _ in range(500):
        n = int(rng.integers(1, 9))
        rects = BOXES[: int(rng.integers(1, 4))]
        starts, ends = random_segments(rng, n)
        small = route._small_segments_hit(starts, ends, rects)
        assert small.dtype == bool and small.shape == (n,)
        assert np.array_equal(small, numpy_verdicts(starts, ends, rects, monkeypatch))


def test_segments_hit_takes_the_small_path_for_a_few_pairs_only(monkeypatch):
    """A handful of robots goes the Python way, a large team the numpy way; both agree."""
    called = []
    inner = route._small_segments_hit
    monkeypatch.setattr(route, "_small_segments_hit",
                        lambda *a: called.append(len(a[0])) or inner(*a))
    rng = np.random.default_rng(7)
    for n in (4, route.SMALL_PAIRS // len(BOXES) + 1):
        starts, ends = random_segments(rng, n)
        route.segments_hit(starts, ends, BOXES)
    assert called == [4]
