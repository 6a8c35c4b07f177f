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
"""

from __future__ import annotations

import math

import numba as nb

from .kernel import _JIT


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
    written and read; kt.parent must number parents first (parent[i] < i)."""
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
