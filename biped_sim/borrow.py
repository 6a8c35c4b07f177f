"""Borrowed views for a compiled call's hot loop: the same arrays and records, without
reference counts.

numba counts references to every array and record (structref) it holds: an array handed
to a compiled function, or read from a record into a local that lives across a loop, is
counted up on entry and down at the end, each an atomic add on the owner's counter.  The
closed loop's period made 302 such counts on arrays (a compiled call passes the tree, the
workspaces and the state to a dozen functions, and each takes 4-20 of them) and 96 on the
records; leaving the arrays' out made the walk 4.1% faster (README, "Borrowed views").
``borrow(x)`` returns ``x`` with every array in it replaced by a view of the same memory
whose owner pointer (numba's meminfo) is null, which numba's counting skips:
``NRT_incref``/``NRT_decref`` return at once on a null pointer.

Records (``biped_sim.kernel.Record``) and namedtuples are rebuilt field by field with
borrowed arrays (a record is a new one, holding the same arrays); numbers are passed as
they are.  The types are the callee's own, so nothing is compiled twice.

The rule that makes it safe: a borrowed value lives only inside the compiled call that
borrowed it, while the call's own arguments (owned references) keep the memory alive.  So
borrow at the top of an entry point (:func:`biped_control.loop.run_chunk`), never return a
borrowed array or a view of one, and never store one where it outlives the call.  The
kernels never assign a record's fields (their arrays are written in place), so a borrowed
record sees and writes exactly the arrays of the original.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic, overload

from .kernel import _RecordType, record_class


@intrinsic
def _unowned(typingctx, arr):
    """The array ``arr`` with a null meminfo (its data, shape, strides and parent kept)."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, value=args[0])
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        return ary._getvalue()
    return arr(arr), codegen


def borrow(x):
    """``x`` (an array, a :class:`~biped_sim.kernel.Record`, a namedtuple of these, or a
    number) with its arrays' reference counts left out; compiled code only (see the
    module docstring for when that is safe)."""
    raise TypeError("borrow() is for compiled code only")


def _rebuild(ctor, fields):
    args = ", ".join(f"borrow(x.{f})" for f in fields)
    ns = {"ctor": ctor, "borrow": borrow}
    exec(f"def impl(x):\n    return ctor({args})\n", ns)
    return ns["impl"]


@overload(borrow, jit_options={"nogil": True})
def _borrow_ol(x):
    if isinstance(x, types.Array):
        return lambda x: _unowned(x)
    if isinstance(x, _RecordType):
        return _rebuild(record_class(x), list(x.field_dict))
    if isinstance(x, types.BaseNamedTuple):
        return _rebuild(x.instance_class, list(x.fields))
    if isinstance(x, (types.Number, types.Boolean, types.NoneType)):
        return lambda x: x
    raise TypingError(f"borrow(): no borrowed form for {x}")
