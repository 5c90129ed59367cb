"""Cheaper calls from Python into numba: a tuple of arguments held by compiled code (one
object for numba to unbox), and a compiled overload's own entry point (no dispatch).

Passing a tuple of many arrays from Python to a compiled function unboxes each array on
every call (about 0.5 us per array: a field's folded cells are 25 arrays, a PBRM query's
fixed arguments 60). :func:`box_args` stores the tuple once in a numba structref;
compiled functions read it as ``box.args`` and a call from Python unboxes one object
(about 0.6 us). The arrays are shared, not copied.
"""

from __future__ import annotations

from numba import njit, types
from numba.experimental import structref
from numba.extending import overload

__all__ = ["ArgsBox", "box_args", "compiled_entry"]


@structref.register
class _ArgsBoxType(types.StructRef):
    """The numba type of :class:`ArgsBox` (one field, ``args``)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ArgsBox(structref.StructRefProxy):
    """A tuple of arguments held by the compiled side (made by :func:`box_args`)."""

    @property
    def args(self) -> tuple:
        """The tuple (boxed anew on each access)."""
        return _box_contents(self)


structref.define_boxing(_ArgsBoxType, ArgsBox)


@njit(cache=True)
def _box_contents(box):
    return box.args


def _new_box(args):  # typed by the overload below; only called from compiled code
    raise NotImplementedError


@overload(_new_box)
def _new_box_impl(args):
    typ = _ArgsBoxType([("args", args)])

    def impl(args):
        box = structref.new(typ)
        box.args = args
        return box

    return impl


@njit(cache=True)
def box_args(args):
    """:class:`ArgsBox` of the tuple ``args``."""
    return _new_box(args)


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
