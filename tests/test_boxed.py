"""Argument boxes held by compiled code (``nscdf._boxed``), owned and borrowed."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from numba import njit

from nscdf._boxed import box_args, box_borrowed


@njit(cache=False)
def _read(box):
    """Sum of the first array, the second tuple's array and number, and the scalar."""
    a, (b, k), x = box.args
    return a.sum() + b.sum() + k + x


@njit(cache=False)
def _write(box, v):
    box.args[0][0] = v


@njit(cache=False)
def _scratch_churn(n):
    """Allocate and release many arrays (reuses freed memory if the box's were freed)."""
    s = 0.0
    for i in range(n):
        t = np.full(64, float(i))
        s += t[0]
    return s


@pytest.mark.parametrize("make", [box_args, box_borrowed])
def test_box_reads_writes_and_keeps_its_arrays_alive(make):
    a = np.arange(5.0)
    b = np.ones(3, dtype=np.int64)
    box = make((a, (b, 7), 0.5))
    assert _read(box) == 10.0 + 3 + 7 + 0.5
    _write(box, 100.0)  # the arrays are shared, not copied: the caller sees the write
    assert a[0] == 100.0
    # the box outlives the caller's references: its arrays stay valid
    del a, b
    gc.collect()
    _scratch_churn(10_000)
    reuse = [np.full(5, -1.0) for _ in range(1000)]  # freed buffers of that size come back
    reuse += [np.full(3, -1, dtype=np.int64) for _ in range(1000)]  # (held to the end)
    assert _read(box) == 110.0 + 3 + 7 + 0.5
    # Python reads the owned tuple, equal to what compiled code reads
    a2, (b2, k2), x2 = box.args
    np.testing.assert_array_equal(a2, [100.0, 1, 2, 3, 4])
    np.testing.assert_array_equal(b2, [1, 1, 1])
    assert (k2, x2) == (7, 0.5)


def test_borrowed_box_answers_as_the_owned_box():
    rng = np.random.default_rng(0)
    args = (rng.random(50), (rng.integers(0, 9, 20), 3), 2.25)
    assert _read(box_borrowed(args)) == _read(box_args(args))
