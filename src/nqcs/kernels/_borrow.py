"""``borrowed(x)``: the same value with every array in it marked as not owned (no reference counting).

numba counts references to every array it passes around: each array handed to a function that may
raise is incremented before the call and decremented after it (an atomic operation on the array's
memory record, about 5 ns), and a tuple of arrays counts every member. A kernel that passes its
packed parameters (a tuple of several dozen arrays) to a user function that can raise (a division,
a bounds check) paid about 0.4 us per right-hand side for it: 70 % of the run time of the paper's
example written as Python functions. The kernel's arguments live for the whole call, so nothing
inside needs to own them: :func:`borrowed` returns a copy of the value whose arrays point at the
same data with a null memory record (numba's counting then does nothing), as ``numba.carray``
views do. Other counted values inside (typed dicts, strings) keep their record and get one
reference more, which numba returns when the copy goes out of scope.

Only for values that outlive every use of the copy: the arguments of a kernel, its own work
arrays. A borrowed array must never be returned from the kernel or stored in a container that is.
"""
from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["borrowed"]


def _strip(context, builder, ty, val):
    if isinstance(ty, types.Array):
        ary = context.make_array(ty)(context, builder, value=val)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        items = [_strip(context, builder, t, builder.extract_value(val, k)) for k, t in enumerate(ty.types)]
        return context.make_tuple(builder, ty, items)
    if context.enable_nrt:
        context.nrt.incref(builder, ty, val)      # a counted value that is not an array: one more owner
    return val


@intrinsic
def borrowed(typingctx, x):
    """``x`` (an array, or a tuple / named tuple nesting arrays) with its arrays not owned; same type."""
    sig = x(x)

    def codegen(context, builder, signature, args):
        return _strip(context, builder, signature.args[0], args[0])

    return sig, codegen
