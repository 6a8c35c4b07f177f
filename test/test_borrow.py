"""Borrowed views (biped_sim.borrow): the same memory as the arrays and records they come
from, with numba's owner pointer null, so that the compiled code counts no references."""

import sys

import numba as nb
import numpy as np
import pytest
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from biped_sim import contact as C
from biped_sim import kernel as K
from biped_sim.borrow import borrow


@intrinsic
def _meminfo_addr(typingctx, arr):
    """The address of an array's meminfo (0 when it has none)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, value=args[0])
        return builder.ptrtoint(ary.meminfo, cgutils.intp_t)
    return types.intp(arr), codegen


@nb.njit
def _owners(ws, x):
    """(meminfo of x, of borrow(x), of ws.M, of borrow(ws).M)."""
    b = borrow(ws)
    return _meminfo_addr(x), _meminfo_addr(borrow(x)), _meminfo_addr(ws.M), _meminfo_addr(b.M)


@nb.njit
def _write_through(ws, hs, x):
    b, h, y = borrow(ws), borrow(hs), borrow(x)
    for i in range(y.shape[0]):
        y[i] = 2.0 * i
        b.rhs[i] = 3.0 * i
        h.q[i] = 4.0 * i
    return h.mode.shape[0] + b.M.shape[0]


@nb.njit
def _give_back(x):
    return borrow(x)


@nb.njit
def _borrow_string(s):
    return borrow(s)


def test_a_borrowed_array_has_no_owner_and_the_original_keeps_its_own(tree):
    ws = K.workspace(tree.n)
    x = np.zeros(tree.n)
    mx, mbx, mM, mbM = _owners(ws, x)
    assert mx != 0 and mM != 0          # what numba counts on
    assert mbx == 0 and mbM == 0        # what it skips


def test_borrowed_views_write_the_same_memory(tree):
    sc = C.scratch(tree.n)
    hs = C.HybridState(q=np.zeros(tree.n), qd=np.zeros(tree.n), mode=np.zeros(C.MODE_LEN, dtype=np.int64),
                       fs=np.zeros(C.FS_LEN), books=np.zeros(C.B_LEN))
    x = np.zeros(tree.n)
    assert _write_through(sc.ws, hs, x) == C.MODE_LEN + tree.n
    i = np.arange(tree.n)
    assert np.array_equal(x, 2.0 * i) and np.array_equal(sc.ws.rhs, 3.0 * i) and np.array_equal(hs.q, 4.0 * i)


def test_an_array_given_back_is_the_original_object_and_nothing_leaks():
    x = np.arange(5.0)
    assert _give_back(x) is x
    before = sys.getrefcount(x)
    for _ in range(1000):
        _give_back(x)
    assert sys.getrefcount(x) == before


def test_borrow_refuses_what_it_has_no_form_for():
    with pytest.raises(nb.core.errors.TypingError, match="no borrowed form"):
        _borrow_string("a string")


def test_borrow_is_for_compiled_code_only():
    with pytest.raises(TypeError, match="compiled code only"):
        borrow(np.zeros(2))
