"""Cheaper calls from Python into numba: a tuple of arguments held by compiled code (one
object for numba to unbox), and a compiled overload's own entry point (no dispatch).

Passing a tuple of many arrays from Python to a compiled function unboxes each array on
every call (about 0.5 us per array: a field's folded cells are 25 arrays, a PBRM query's
fixed arguments 60). :func:`box_args` stores the tuple once in a numba structref;
compiled functions read it as ``box.args`` and a call from Python unboxes one object
(about 0.6 us). The arrays are shared, not copied.

:func:`box_borrowed` stores the same arrays as borrowed views: without an owner of their
own (numba's memory-info pointer null), so that the compiled code's reference counts on
them are a test and a return instead of an atomic update of an owner's count in memory.
Passed down a chain of compiled calls (a checked segment passes the checker's 33 model
arrays through four functions), those counts were 13 % of a warm PBRM* query's samples
(docs/design.md). The box also holds the tuple itself, which keeps the arrays alive as
long as the box; compiled code must not return a borrowed array, or a view of one, to
Python (it would not keep the box alive): read such arrays in Python through
:attr:`ArgsBox.args`, which returns the owned tuple.
"""

from __future__ import annotations

from numba import njit, types
from numba.core import cgutils
from numba.experimental import structref
from numba.extending import intrinsic, overload

__all__ = ["ArgsBox", "box_args", "box_borrowed", "compiled_entry"]


@structref.register
class _ArgsBoxType(types.StructRef):
    """The numba type of :class:`ArgsBox` (fields ``args``, what compiled code reads, and
    ``keep``, the tuple as given: the same for :func:`box_args`, the owner of the borrowed
    arrays for :func:`box_borrowed`)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ArgsBox(structref.StructRefProxy):
    """A tuple of arguments held by the compiled side (made by :func:`box_args`)."""

    @property
    def args(self) -> tuple:
        """The tuple as given (boxed anew on each access; owned arrays, also for
        :func:`box_borrowed`)."""
        return _box_contents(self)


structref.define_boxing(_ArgsBoxType, ArgsBox)


@njit(cache=True)
def _box_contents(box):
    return box.keep


def _new_box(args, keep):  # typed by the overload below; only called from compiled code
    raise NotImplementedError


@overload(_new_box)
def _new_box_impl(args, keep):
    typ = _ArgsBoxType([("args", args), ("keep", keep)])

    def impl(args, keep):
        box = structref.new(typ)
        box.args = args
        box.keep = keep
        return box

    return impl


def _borrow_value(context, builder, typ, value):
    """``value`` of numba type ``typ`` with every array in it (through nested tuples)
    borrowed: the same data, shape and strides, no memory-info or parent object; other
    members are passed on with a new reference."""
    if isinstance(typ, types.Array):
        ary = context.make_array(typ)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(typ, types.BaseTuple):
        items = [_borrow_value(context, builder, t, builder.extract_value(value, i))
                 for i, t in enumerate(typ)]
        return context.make_tuple(builder, typ, items)
    context.nrt.incref(builder, typ, value)
    return value


@intrinsic
def _borrow_all(typingctx, args):
    """``args`` with its arrays borrowed (:func:`_borrow_value`); the same numba type."""

    def codegen(context, builder, sig, llargs):
        return _borrow_value(context, builder, sig.args[0], llargs[0])

    return args(args), codegen


@njit(cache=True)
def box_args(args):
    """:class:`ArgsBox` of the tuple ``args``."""
    return _new_box(args, args)


@njit(cache=True)
def box_borrowed(args):
    """:class:`ArgsBox` of the tuple ``args`` whose compiled readers get its arrays
    borrowed (see the module docstring: never return one of them, or a view of one, from
    compiled code)."""
    return _new_box(_borrow_all(args), args)


def compiled_entry(dispatcher, args: tuple):
    """The compiled overload of the numba ``dispatcher`` for the types of ``args``, called
    without numba's dispatch, or None if there is none (not compiled for them yet).

    A dispatcher call types every argument and looks the signature up before it unboxes
    them; for a structref holding a long tuple (a PBRM query's fixed arguments) the type's
    hash alone makes that 10-40 us per call, measured from the call to the first statement
    of the compiled function (4-22 us through the overload's own entry point, which only
    unboxes). The caller must keep passing arguments of exactly these types: the entry
    point converts, it does not re-dispatch."""
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        return dispatcher.overloads[sig].entry_point
    except (KeyError, AttributeError, TypeError, ValueError):
        return None
