"""Scratch arrays on the stack of a compiled function.

A numba function that allocates its scratch with ``np.zeros`` pays for the allocation, the
reference counts and the release on every call (about 50 ns per array in the collision
kernel, which allocates 27 per call). Passed in by the caller instead, the scratch arrays
may alias the function's inputs, so LLVM keeps reloading the inputs after each store (the
kernel's rows got slower: docs/design.md). Memory from ``alloca`` has neither cost: it is
released when the function returns, and LLVM knows it aliases nothing else.

:func:`zeros1` .. :func:`zeros3` and :func:`empty1` return C-ordered arrays over such
memory (no reference-counted owner), of the same numba type as ``np.zeros``'s. Rules, since
the memory lives in the frame of the compiled function the helper is inlined into:

- call them only in straight-line code at a function's top level, never inside a loop (each
  call grows the frame until the function returns);
- never return such an array, store it where it outlives the call, or let a Python object
  see it;
- requests over :data:`STACK_LIMIT` bytes get ``np.zeros`` / ``np.empty`` (heap) instead.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import carray, njit, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

__all__ = ["STACK_LIMIT", "empty1", "zeros1", "zeros2", "zeros3"]

#: largest scratch array (bytes) put on the stack; larger ones go to the heap
STACK_LIMIT = 1 << 16


def _dtype_of(dtype_class) -> types.Type:
    if not isinstance(dtype_class, types.NumberClass):
        raise TypingError(f"expected a numpy scalar type such as np.float64, got {dtype_class}")
    return dtype_class.dtype


@intrinsic
def _alloca(typingctx, count, dtype_class):
    """``count`` elements of ``dtype`` in the calling function's frame (uninitialised)."""
    elt = _dtype_of(dtype_class)

    def codegen(context, builder, sig, args):
        n = context.cast(builder, args[0], sig.args[0], types.intp)
        ptr = builder.alloca(context.get_data_type(elt), size=n)
        ptr.align = 16
        return ptr

    return types.CPointer(elt)(count, dtype_class), codegen


@intrinsic
def _zero(typingctx, ptr, count):
    """Set ``count`` elements at ``ptr`` to zero bytes."""

    def codegen(context, builder, sig, args):
        n = context.cast(builder, args[1], sig.args[1], types.intp)
        size = context.get_abi_sizeof(context.get_data_type(sig.args[0].dtype))
        cgutils.memset(builder, args[0], builder.mul(n, ir.Constant(n.type, size)), 0)
        return context.get_dummy_value()

    return types.void(ptr, count), codegen


@intrinsic
def _itemsize(typingctx, dtype_class):
    """Bytes per element of ``dtype`` (a compile-time constant)."""
    elt = _dtype_of(dtype_class)

    def codegen(context, builder, sig, args):
        return context.get_constant(types.intp, context.get_abi_sizeof(context.get_data_type(elt)))

    return types.intp(dtype_class), codegen


@njit(inline="always")
def _fits(count, dtype):
    return count * _itemsize(dtype) <= STACK_LIMIT


@njit(inline="always")
def zeros1(n, dtype):
    """``np.zeros(n, dtype)`` on the stack (see the module's rules)."""
    if not _fits(n, dtype):
        return np.zeros(n, dtype)
    p = _alloca(n, dtype)
    _zero(p, n)
    return carray(p, (n,))


@njit(inline="always")
def empty1(n, dtype):
    """``np.empty(n, dtype)`` on the stack (see the module's rules)."""
    if not _fits(n, dtype):
        return np.empty(n, dtype)
    return carray(_alloca(n, dtype), (n,))


@njit(inline="always")
def zeros2(a, b, dtype):
    """``np.zeros((a, b), dtype)`` on the stack (see the module's rules)."""
    if not _fits(a * b, dtype):
        return np.zeros((a, b), dtype)
    p = _alloca(a * b, dtype)
    _zero(p, a * b)
    return carray(p, (a, b))


@njit(inline="always")
def zeros3(a, b, c, dtype):
    """``np.zeros((a, b, c), dtype)`` on the stack (see the module's rules)."""
    if not _fits(a * b * c, dtype):
        return np.zeros((a, b, c), dtype)
    p = _alloca(a * b * c, dtype)
    _zero(p, a * b * c)
    return carray(p, (a, b, c))
