"""Scratch arrays on a compiled function's stack (``nscdf._stack``)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from nscdf._stack import STACK_LIMIT, empty1, zeros1, zeros2, zeros3


@njit(cache=False)
def _fill(a, b, c, k):
    """Scratch of each helper filled from ``k``; returns their contents as heap copies."""
    x = zeros1(a, np.float64)
    y = zeros2(a, b, np.int64)
    z = zeros3(a, b, c, np.bool_)
    e = empty1(a, np.uint64)
    zero = x.sum() + y.sum() + z.sum()  # before any write: all zero
    for i in range(a):
        x[i] += k + i
        e[i] = i
        for j in range(b):
            y[i, j] += k * i - j
            for m in range(c):
                z[i, j, m] = (i + j + m + k) % 3 == 0
    return zero, x.copy(), y.copy(), z.copy(), e.copy()


@njit(cache=False)
def _calls(n, a):
    """``n`` calls of :func:`_fill` (a stack that grew per call would overflow)."""
    s = 0.0
    for k in range(n):
        s += _fill(a, 2, 2, k)[1][0]
    return s


@pytest.mark.parametrize("a", [0, 1, 5, STACK_LIMIT // 8 + 1])  # the last one on the heap
def test_stack_scratch_is_numpy_scratch(a):
    k = 7
    zero, x, y, z, e = _fill(a, 3, 2, k)
    i, j, m = np.meshgrid(np.arange(a), np.arange(3), np.arange(2), indexing="ij")
    assert zero == 0.0
    np.testing.assert_array_equal(x, k + np.arange(a, dtype=float))
    np.testing.assert_array_equal(y, (k * i - j)[:, :, 0])
    np.testing.assert_array_equal(z, (i + j + m + k) % 3 == 0)
    np.testing.assert_array_equal(e, np.arange(a, dtype=np.uint64))
    assert x.dtype == np.float64 and y.dtype == np.int64 and z.dtype == np.bool_


def test_stack_scratch_is_released_at_each_return():
    # 200,000 calls of about 32 KB of stack each: 6.4 GB if the frames were never released
    a = 32_000 // (8 + 16 + 4 + 8)
    assert _calls(200_000, a) == sum(range(200_000))


def test_stack_scratch_names_a_bad_dtype():
    @njit(cache=False)
    def bad(n):
        return zeros1(n, 3.0).sum()

    with pytest.raises(TypingError, match="numpy scalar type"):
        bad(3)
