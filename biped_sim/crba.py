"""M(q) by the composite-rigid-body algorithm in world axes, from the step's world frames.

The kernel's :func:`biped_sim.kernel._mass_matrix` works in the bodies' own frames: it
carries each subtree's composite inertia to its parent through a rotation and a parallel
axis (about 90 multiplications a body), and each column's force up every ancestor joint
through a rotation and a cross product (about 30 a joint).  The contact step already has
every body's world rotation and origin (:func:`biped_sim.contact.frames.frames_at`, the tree's
ground frame at the origin), so here everything is taken about the world origin O in world
axes (Featherstone, *Rigid Body Dynamics Algorithms*, sec. 6.2, with Plücker coordinates at O):

* body i's inertia about O: mass m_i, first moment h_i = m_i c_i (c_i its centre of mass),
  rotational inertia I_O = W_R_i I_i W_R_i^T + m_i (|c_i|^2 1 - c_i c_i^T), I_i the inertia
  about the centre of mass in the body's frame; a subtree's composite inertia is the plain
  sum of its bodies' (no transport: they are all about O);
* joint j's motion subspace S_j = (w_j, p_j x w_j) for a revolute joint of world axis w_j
  through p_j (the angular velocity and the velocity of the body point at O), (0, w_j) for
  a prismatic one;
* the momentum of subtree j moving with S_j: linear L = m v + w x h, angular about O
  H = I_O w + h x v (for S_j = (w, v)); then M[k, j] = S_k . (H, L) for every ancestor k
  of j (and k = j): six multiplications each instead of a transport;
* ar[j] = L_z: the vertical force the ground exerts on the root per unit q_ddot_j (the
  support's normal-force row; the tree's ground frame is the world's axes).

Same matrix as the kernel's, to rounding (``test/test_crba_ltl.py``), at about a third of
its work; it fills the kernel workspace's M and ar as :func:`~biped_sim.kernel._mass_matrix`
does, and its Ic, hc, mc with the composites about O.
"""

from __future__ import annotations

import numba as nb

from .kernel import _JIT, world_axis_of


@nb.njit(**_JIT)
def mass_matrix_world(kt, WR, Wp, ws):
    """M(q) (n, n) into ws.M and the support's normal-force row into ws.ar, from the
    world frames WR (n, 3, 3), Wp (n, 3) [m] of the same q (root frame at the origin).

    Entries between joints on different branches are zero (written only when ws last served
    another tree, ws.Mpar; :func:`biped_sim.kernel._mass_matrix` keeps ws.Mpar too, and nothing
    else writes ws.M); M is symmetric by construction.
    Writes the composites about O into ws.Ic (n, 3, 3), ws.hc (n, 3), ws.mc (n), the
    joints' motion subspaces into ws.Sw (n, 6) (angular, then linear part), and for
    :func:`biped_sim.rnea.bias_world` each body's rotational inertia about its centre of
    mass in world axes, ws.Iw (n, 3, 3), and its centre of mass from its origin, ws.rc (n, 3)."""
    if kt.principal:
        _mass_matrix_world(kt, WR, Wp, ws, True)
    else:
        _mass_matrix_world(kt, WR, Wp, ws, False)


@nb.njit(inline="always", **_JIT)
def _mass_matrix_world(kt, WR, Wp, ws, principal):
    """:func:`mass_matrix_world`, written once and inlined twice: ``principal`` (a constant
    where inlined) True leaves the products with the zero entries of the links' diagonal
    inertias out of R I (the same numbers: the terms left out are exact zeros; 0.95 -> 0.83
    us), which a test inside the loop over the bodies would cost back."""
    n = kt.mass.shape[0]
    # in locals before the loops (see kernel.Record)
    Ic, hc, mc, M, S, Iw, rc, ar = ws.Ic, ws.hc, ws.mc, ws.M, ws.Sw, ws.Iw, ws.rc, ws.ar
    mass, inertia, com, jtype, parent, axis = kt.mass, kt.inertia, kt.com, kt.jtype, kt.parent, kt.axis
    # M's entries between joints on different branches are zero and never written below:
    # they are cleared only when this workspace's M was last cleared for another tree
    # (ws.Mpar: the parent array it was cleared for; a re-rooted tree has another), which
    # saves clearing n x n entries at every solve
    Mpar = ws.Mpar
    same = True
    for i in range(n):
        if Mpar[i] != parent[i]:
            same = False
    if not same:
        for r in range(n):
            for c in range(n):
                M[r, c] = 0.0
        for i in range(n):
            Mpar[i] = parent[i]
    for i in range(n):
        m = mass[i]
        Ri = WR[i]
        I = inertia[i]
        s0, s1, s2 = com[i, 0], com[i, 1], com[i, 2]
        r0 = Ri[0, 0] * s0 + Ri[0, 1] * s1 + Ri[0, 2] * s2
        r1 = Ri[1, 0] * s0 + Ri[1, 1] * s1 + Ri[1, 2] * s2
        r2 = Ri[2, 0] * s0 + Ri[2, 1] * s1 + Ri[2, 2] * s2
        rc[i, 0], rc[i, 1], rc[i, 2] = r0, r1, r2
        c0 = Wp[i, 0] + r0
        c1 = Wp[i, 1] + r1
        c2 = Wp[i, 2] + r2
        # A = R I, then R I R^T (symmetric: the upper triangle, mirrored)
        if principal:
            a00, a01, a02 = Ri[0, 0] * I[0, 0], Ri[0, 1] * I[1, 1], Ri[0, 2] * I[2, 2]
            a10, a11, a12 = Ri[1, 0] * I[0, 0], Ri[1, 1] * I[1, 1], Ri[1, 2] * I[2, 2]
            a20, a21, a22 = Ri[2, 0] * I[0, 0], Ri[2, 1] * I[1, 1], Ri[2, 2] * I[2, 2]
        else:
            a00 = Ri[0, 0] * I[0, 0] + Ri[0, 1] * I[1, 0] + Ri[0, 2] * I[2, 0]
            a01 = Ri[0, 0] * I[0, 1] + Ri[0, 1] * I[1, 1] + Ri[0, 2] * I[2, 1]
            a02 = Ri[0, 0] * I[0, 2] + Ri[0, 1] * I[1, 2] + Ri[0, 2] * I[2, 2]
            a10 = Ri[1, 0] * I[0, 0] + Ri[1, 1] * I[1, 0] + Ri[1, 2] * I[2, 0]
            a11 = Ri[1, 0] * I[0, 1] + Ri[1, 1] * I[1, 1] + Ri[1, 2] * I[2, 1]
            a12 = Ri[1, 0] * I[0, 2] + Ri[1, 1] * I[1, 2] + Ri[1, 2] * I[2, 2]
            a20 = Ri[2, 0] * I[0, 0] + Ri[2, 1] * I[1, 0] + Ri[2, 2] * I[2, 0]
            a21 = Ri[2, 0] * I[0, 1] + Ri[2, 1] * I[1, 1] + Ri[2, 2] * I[2, 1]
            a22 = Ri[2, 0] * I[0, 2] + Ri[2, 1] * I[1, 2] + Ri[2, 2] * I[2, 2]
        cc = c0 * c0 + c1 * c1 + c2 * c2
        k00 = a00 * Ri[0, 0] + a01 * Ri[0, 1] + a02 * Ri[0, 2]
        k01 = a00 * Ri[1, 0] + a01 * Ri[1, 1] + a02 * Ri[1, 2]
        k02 = a00 * Ri[2, 0] + a01 * Ri[2, 1] + a02 * Ri[2, 2]
        k11 = a10 * Ri[1, 0] + a11 * Ri[1, 1] + a12 * Ri[1, 2]
        k12 = a10 * Ri[2, 0] + a11 * Ri[2, 1] + a12 * Ri[2, 2]
        k22 = a20 * Ri[2, 0] + a21 * Ri[2, 1] + a22 * Ri[2, 2]
        Iwi = Iw[i]
        Iwi[0, 0], Iwi[0, 1], Iwi[0, 2] = k00, k01, k02
        Iwi[1, 0], Iwi[1, 1], Iwi[1, 2] = k01, k11, k12
        Iwi[2, 0], Iwi[2, 1], Iwi[2, 2] = k02, k12, k22
        j00 = k00 + m * (cc - c0 * c0)
        j01 = k01 - m * c0 * c1
        j02 = k02 - m * c0 * c2
        j11 = k11 + m * (cc - c1 * c1)
        j12 = k12 - m * c1 * c2
        j22 = k22 + m * (cc - c2 * c2)
        Ici = Ic[i]
        Ici[0, 0], Ici[0, 1], Ici[0, 2] = j00, j01, j02
        Ici[1, 0], Ici[1, 1], Ici[1, 2] = j01, j11, j12
        Ici[2, 0], Ici[2, 1], Ici[2, 2] = j02, j12, j22
        mc[i] = m
        hc[i, 0], hc[i, 1], hc[i, 2] = m * c0, m * c1, m * c2
        # the joint's motion subspace about O
        w0, w1, w2 = world_axis_of(axis, parent, WR, i)
        if jtype[i] == 1:
            S[i, 0], S[i, 1], S[i, 2] = 0.0, 0.0, 0.0
            S[i, 3], S[i, 4], S[i, 5] = w0, w1, w2
        else:
            x0, x1, x2 = Wp[i, 0], Wp[i, 1], Wp[i, 2]
            S[i, 0], S[i, 1], S[i, 2] = w0, w1, w2
            S[i, 3] = x1 * w2 - x2 * w1
            S[i, 4] = x2 * w0 - x0 * w2
            S[i, 5] = x0 * w1 - x1 * w0
    # composites: children after parents (parent[i] < i), all about O: plain sums
    for i in range(n - 1, 0, -1):
        p = parent[i]
        if p < 0:
            continue
        mc[p] += mc[i]
        for r in range(3):
            hc[p, r] += hc[i, r]
            for c in range(3):
                Ic[p, r, c] += Ic[i, r, c]
    for j in range(n):
        m = mc[j]
        h0, h1, h2 = hc[j, 0], hc[j, 1], hc[j, 2]
        I = Ic[j]
        w0, w1, w2 = S[j, 0], S[j, 1], S[j, 2]
        v0, v1, v2 = S[j, 3], S[j, 4], S[j, 5]
        # L = m v + w x h,  H = I_O w + h x v
        L0 = m * v0 + (w1 * h2 - w2 * h1)
        L1 = m * v1 + (w2 * h0 - w0 * h2)
        L2 = m * v2 + (w0 * h1 - w1 * h0)
        H0 = I[0, 0] * w0 + I[0, 1] * w1 + I[0, 2] * w2 + (h1 * v2 - h2 * v1)
        H1 = I[1, 0] * w0 + I[1, 1] * w1 + I[1, 2] * w2 + (h2 * v0 - h0 * v2)
        H2 = I[2, 0] * w0 + I[2, 1] * w1 + I[2, 2] * w2 + (h0 * v1 - h1 * v0)
        M[j, j] = w0 * H0 + w1 * H1 + w2 * H2 + v0 * L0 + v1 * L1 + v2 * L2
        k = parent[j]
        while k >= 0:
            val = (S[k, 0] * H0 + S[k, 1] * H1 + S[k, 2] * H2
                   + S[k, 3] * L0 + S[k, 4] * L1 + S[k, 5] * L2)
            M[j, k] = val
            M[k, j] = val
            k = parent[k]
        ar[j] = L2
