"""Featherstone's LTL factorization of the joint-space inertia matrix, exploiting the tree.

M(q) of a kinematic tree has M[i, j] = 0 unless one of i, j is an ancestor of the other
(the joints on different branches do not share a subtree).  With the coordinates numbered
parents first (``parent[i] < i``), factoring M = L^T L from the leaves up (Featherstone,
*Rigid Body Dynamics Algorithms*, 2008, sec. 6.5) creates no fill-in: L[i, j] is nonzero
only for j an ancestor of i or i itself.  Each column of the factor touches the chain of
its ancestors only, so the factor costs sum(depth^2)/2 multiplications instead of the dense
Cholesky's k^3/6, and a solve sum(depth) instead of k^2 (k = 16 free coordinates of the
18-coordinate biped, depths 1-11: about half the factor and a third of each solve).

A mode that locks coordinates (the support's slip y1 and pivot q1, :mod:`biped_sim.dynamics`)
factors M restricted to the free ones; removing a coordinate from a tree keeps the
structure, with each free coordinate's parent its nearest free ancestor (``_local_parents``).
(Walking the chains from rows of ancestor indices instead of link by link was slower, 0.69
against 0.55 us a factor: the two-index loads cost more than the links' latency.)

Factor and solves are written for the contact step's stage (:func:`biped_sim.contact.solve.stage`,
:func:`biped_sim.contact.impact.impact`) and take the same arrays as the dense
:func:`biped_sim.kernel._chol` / :func:`biped_sim.kernel._chol_solve` they replace there
(the dense pair stays the core kernel's, and the test of this one).

For the biped's tree and the free sets of its common modes (point and surface contact, a
slipping point support) both are written out by :mod:`biped_sim.ltl_codegen` into
:mod:`biped_sim.ltl_unrolled`: the same statements in the same order with constant indices,
so the same numbers, at about half the time (0.51 -> 0.24 us a factor, 0.28 -> 0.16 us a
solve).  :func:`ltl` picks them when the tree's parents and the free set are theirs (and
notes which in ws.lv for :func:`ltl_solve`); anything else takes the loops below.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import ltl_unrolled as U
from .kernel import _JIT

_PARENT = np.array(U.PARENT, dtype=np.int64)
# ws.lv: which factor is in ws.L (the unrolled variants, or the loops)
LV_LOOPS, LV_POINT, LV_SLIP_POINT, LV_SURFACE = -1, 0, 1, 2
_FIRST = np.array([U.FREE["point"], U.FREE["slip_point"], U.FREE["surface"]], dtype=np.int64)


@nb.njit(**_JIT)
def _variant(parent, free):
    """The unrolled variant (LV_*) for this tree and free set, LV_LOOPS if none."""
    n = parent.shape[0]
    if n != _PARENT.shape[0]:
        return LV_LOOPS
    for i in range(n):
        if parent[i] != _PARENT[i]:
            return LV_LOOPS
    k = free.shape[0]
    first = n - k
    for v in range(_FIRST.shape[0]):
        if _FIRST[v] == first:
            for a in range(k):
                if free[a] != first + a:
                    return LV_LOOPS
            return v
    return LV_LOOPS


@nb.njit(**_JIT)
def _local_parents(parent, free, lp, loc):
    """lp[a]: the position in ``free`` of free coordinate a's nearest free ancestor (-1:
    none); loc (n,) is scratch (coordinate -> position in ``free``, -1 when locked)."""
    n = parent.shape[0]
    k = free.shape[0]
    for i in range(n):
        loc[i] = -1
    for a in range(k):
        loc[free[a]] = a
    for a in range(k):
        p = parent[free[a]]
        while p >= 0 and loc[p] < 0:
            p = parent[p]
        lp[a] = loc[p] if p >= 0 else -1


@nb.njit(**_JIT)
def ltl(kt, M, free, ws):
    """Factor M[free, free] = L^T L into ws.L (lower triangular with the tree's sparsity, by
    position in ``free``; the local parents in ws.lp for :func:`ltl_solve`).  False if
    M[free, free] is not positive definite.  Only the entries of the ancestor chains are
    written and read; kt.parent must number parents first (parent[i] < i).  The local
    parents (ws.lp) are filled only by the loops (ws.lv[0] == LV_LOOPS)."""
    v = _variant(kt.parent, free)
    ws.lv[0] = v
    if v == LV_POINT:
        return U.factor_point(M, ws.L)
    if v == LV_SLIP_POINT:
        return U.factor_slip_point(M, ws.L)
    if v == LV_SURFACE:
        return U.factor_surface(M, ws.L)
    return ltl_loops(kt, M, free, ws)


@nb.njit(**_JIT)
def ltl_loops(kt, M, free, ws):
    """:func:`ltl` by the loops over the ancestor chains, for any tree and free set (fills
    ws.lp, sets ws.lv[0] = LV_LOOPS)."""
    ws.lv[0] = LV_LOOPS
    L, lp = ws.L, ws.lp
    _local_parents(kt.parent, free, lp, ws.loc)
    k = free.shape[0]
    for a in range(k):
        ia = free[a]
        b = a
        while b >= 0:
            L[a, b] = M[ia, free[b]]
            b = lp[b]
    for a in range(k - 1, -1, -1):
        d = L[a, a]
        if d <= 0.0:
            return False
        d = math.sqrt(d)
        L[a, a] = d
        i = lp[a]
        while i >= 0:
            L[a, i] /= d
            i = lp[i]
        i = lp[a]
        while i >= 0:
            lai = L[a, i]
            j = i
            while j >= 0:
                L[i, j] -= lai * L[a, j]
                j = lp[j]
            i = lp[i]
    return True


@nb.njit(**_JIT)
def ltl_solve(ws, free, rhs_full, out_full):
    """out_full[free] = M_ff^-1 rhs_full[free] with the factor of :func:`ltl` in ws (M = L^T L:
    L^T y = rhs, then L x = y); out_full elsewhere 0.  ws.y (k,) is scratch."""
    v = ws.lv[0]
    if v == LV_POINT:
        U.solve_point(ws.L, rhs_full, out_full)
    elif v == LV_SLIP_POINT:
        U.solve_slip_point(ws.L, rhs_full, out_full)
    elif v == LV_SURFACE:
        U.solve_surface(ws.L, rhs_full, out_full)
    else:
        ltl_solve_loops(ws, free, rhs_full, out_full)


@nb.njit(**_JIT)
def ltl_solve_loops(ws, free, rhs_full, out_full):
    """:func:`ltl_solve` by the loops, after :func:`ltl_loops`."""
    L, lp, y = ws.L, ws.lp, ws.y
    k = free.shape[0]
    n = out_full.shape[0]
    for a in range(k):
        y[a] = rhs_full[free[a]]
    for a in range(k - 1, -1, -1):
        ya = y[a] / L[a, a]
        y[a] = ya
        j = lp[a]
        while j >= 0:
            y[j] -= L[a, j] * ya
            j = lp[j]
    for a in range(k):
        s = y[a]
        j = lp[a]
        while j >= 0:
            s -= L[a, j] * y[j]
            j = lp[j]
        y[a] = s / L[a, a]
    for i in range(n):
        out_full[i] = 0.0
    for a in range(k):
        out_full[free[a]] = y[a]
