"""Bit-for-bit comparison for tests of the small-team paths against the numpy ones."""

import numpy as np


def same(a, b) -> bool:
    """Equal bit for bit: dtype, shape, the sign of a zero and NaN included."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind != "f":
        return bool(np.array_equal(a, b))
    return bool(np.array_equal(a, b, equal_nan=True)
                and np.array_equal(np.signbit(a), np.signbit(b)))
