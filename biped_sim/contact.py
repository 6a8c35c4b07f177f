"""Hybrid contact dynamics kernel (numba): contact forces, friction, impacts, events.

The supporting foot is the root of the tree: its contact is the locked or free
coordinates y1 (slip) and q1 (pivot), so the dimension of Eq. 15 changes with the
gait mode.  The other foot's heel and toe points, and the joint range stops, are
unilateral constraints solved together with Eq. 15 at every RK4 stage:

    M_ff q_ddot_f = tau_f - h_f - g_f - D q_dot_f + sum_r G_r^T lambda_r + e_y1 (-mu_k s N_sup)
    J_r q_ddot    = -J_dot_r q_dot - 2 a J_r q_dot - a^2 phi_r          (each active row r)

Sticking contact rows are the point's y and z (G = J); a slipping point has only its
normal row with the kinetic friction folded into its force column
(G = J_z - mu_k s J_y, s the sign of the slip velocity).  A slipping support foot
gets the kinetic friction -mu_k s N_sup on y1 (Eq. 14) where N_sup, the support's
normal force, is itself affine in q_ddot (``ws.ar``).  ``a`` is a Baumgarte rate that
only corrects round-off drift.

Everything here is compiled and allocation-free; :mod:`biped_sim.plant` drives it
and owns the decisions that change the tree (support exchange).

Mode array (int64, ``MODE_LEN``):

=====  ====================================================================
index  meaning
=====  ====================================================================
0      support y1 free (support foot slipping)
1      support q1 free (point contact: tiptoe on the toe, or on the heel)
2      support slip sign s (+1/-1: sign of y1_dot while slipping)
3, 4   free-foot toe, heel in contact (0/1)
5      free-foot tangential state: 1 stick, 2 slip (while in contact)
6      free-foot slip sign
7      free-foot point carrying the stick (tangential) row: 0 toe, 1 heel
8      free foot fully airborne since the last support exchange (0/1)
9      free foot just left the floor as a lifting support (0/1): it is not put back
       on the floor by the resting check (only by a touchdown impact) until it rises
       above the clearance; this breaks the support ping-pong of a double support
10     the rooted support is being pulled (its normal force < 0, held: Geo.rooted)
11     the support may not start slipping before time advances: a slip started at this
       instant made it pull (the slipping mode is inconsistent, so it sticks)
12     hold: the force-decided transitions came back to a mode already visited at this
       instant (a cycle: no mode is consistent, as in the Painleve case); the current mode
       is held until time advances, and ``inconsistent_contact`` is recorded
13..   joint stop k active (0/1)
=====  ====================================================================

Both sole points of a foot lying on the floor have the same horizontal velocity
(a flat foot only pitches), so a foot sticks or slips as a whole: one tangential
row carries its friction, whose cone is checked against the sum of its normal forces.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np

from .kernel import _JIT, _bias, _chol, _chol_solve, _joint_transforms, _mass_matrix

AIR, STICK, SLIP = 0, 1, 2
(M_Y1, M_Q1, M_SS, M_CT, M_CH, M_FT, M_FS, M_AP, M_AIRBORNE, M_JUSTLEFT, M_PULL, M_SLIPBLOCK, M_HOLD,
 M_STOP) = range(14)
MAX_VISITED = 24    # modes remembered at one instant (cycle detection)
MAX_STOPS = 16
MODE_LEN = M_STOP + MAX_STOPS
MAX_ROWS = 4 + MAX_STOPS

# forces/powers array (float64, F_LEN)
F_NSUP, F_FSUP, F_TAU1, F_NHEEL, F_NTOE = 0, 1, 2, 3, 4
F_LN = 5            # 5, 6: free toe/heel normal force [N]
F_LT = 7            # 7, 8: free toe/heel tangential force [N]
F_PFRIC = 9         # friction power (<= 0) [W]
F_PCON = 10         # power of the constraint forces along their rows (drift; ~0) [W]
F_PSTOP = 11        # power of the stop forces [W]
F_SLIPC = 12        # the slipping support's normal-force coefficient (see stage(); 1 without slip)
F_FSLIPC = 13       # the same for the slipping free foot: least over its normal rows (1 without slip)
F_STOP = 14         # 14.. stop forces
F_LEN = F_STOP + MAX_STOPS

# books (float64, B_LEN): integrated over the run.  B_PULL*: the rooted support's pull
# (time [s], impulse [N s] of -N_sup while N_sup < 0, most negative N_sup [N]), each
# interval between events taken with its start force (intervals are <= one period)
B_INPUT, B_VISC, B_FRIC, B_CON, B_STOP, B_IMPACT, B_STOPIMP, B_PULLT, B_PULLI, B_PULLMIN = range(10)
B_LEN = 10

# fs: float state carried with the mode: [anchor y of the stick row (tree ground frame) [m],
#     world z of the tree's ground frame [m]]
FS_ANCHOR, FS_ROOTZ = 0, 1
FS_LEN = 2

Geo = namedtuple("Geo", "foot_body sup_body pts_free pts_sup foot_len pivot_is_toe mu_s mu_k alpha "
                        "n_stops stop_idx stop_lim stop_sign check_body check_off head_body head_off "
                        "fall_head_z need_airborne clearance stop_k stop_c rooted integrator",
                 defaults=(False, 0))  # the plant always sets both from simulation.*
CWork = namedtuple("CWork", "WR Wp J Jd G X A rhsA sol phi rows_kind rows_pt qdd forces W_vpt "
                            "gcache dcache gq gqd gmode gvalid adv advi vis visn S Y")


def cworkspace(n: int) -> CWork:
    z = np.zeros
    return CWork(WR=z((n, 3, 3)), Wp=z((n, 3)), J=z((MAX_ROWS, n)), Jd=z(MAX_ROWS), G=z((MAX_ROWS + 1, n)),
                 X=z((MAX_ROWS + 2, n)), A=z((MAX_ROWS + 1, MAX_ROWS + 1)), rhsA=z(MAX_ROWS + 1),
                 sol=z(MAX_ROWS + 1), phi=z(MAX_ROWS), rows_kind=np.zeros(MAX_ROWS, dtype=np.int64),
                 rows_pt=np.zeros(MAX_ROWS, dtype=np.int64), qdd=z(n), forces=z(F_LEN), W_vpt=z((2, 3)),
                 gcache=z(N_EVCAND), dcache=z(N_EVCAND), gq=z(n), gqd=z(n),
                 gmode=np.zeros(MODE_LEN, dtype=np.int64), gvalid=np.zeros(1, dtype=np.int64),
                 # scratch rows of advance()/helpers, so that a step allocates nothing
                 adv=z((34, max(n, N_EVCAND, 5))), advi=np.zeros(N_EVCAND, dtype=np.int64),
                 # the modes visited at the current instant (cycle detection in advance())
                 vis=np.zeros((MAX_VISITED, MODE_LEN), dtype=np.int64), visn=np.zeros(1, dtype=np.int64),
                 S=z((MAX_ROWS + 1, MAX_ROWS + 1)), Y=z(n))


# ----------------------------------------------------------------------------- kinematics helpers

@nb.njit(**_JIT)
def world_frames(kt, ws, WR, Wp):
    """World rotation/origin of every body (root frame at the origin), from ws.R, ws.ph."""
    n = kt.mass.shape[0]
    for i in range(n):
        p = kt.parent[i]
        if p < 0:
            for r in range(3):
                for c in range(3):
                    WR[i, r, c] = ws.R[i, r, c]
                Wp[i, r] = ws.ph[i, r]
        else:
            for r in range(3):
                acc = 0.0
                for c in range(3):
                    s = 0.0
                    for k in range(3):
                        s += WR[p, r, k] * ws.R[i, k, c]
                    WR[i, r, c] = s
                    acc += WR[p, r, c] * ws.ph[i, c]
                Wp[i, r] = Wp[p, r] + acc


@nb.njit(**_JIT)
def point_world(WR, Wp, b, off, out):
    for r in range(3):
        out[r] = Wp[b, r] + WR[b, r, 0] * off[0] + WR[b, r, 1] * off[1] + WR[b, r, 2] * off[2]


@nb.njit(**_JIT)
def point_jac_row(kt, WR, Wp, b, off, comp, row):
    """Row ``comp`` (0 x, 1 y, 2 z) of the world position Jacobian of a point of body b."""
    n = kt.mass.shape[0]
    for j in range(n):
        row[j] = 0.0
    P0 = Wp[b, 0] + WR[b, 0, 0] * off[0] + WR[b, 0, 1] * off[1] + WR[b, 0, 2] * off[2]
    P1 = Wp[b, 1] + WR[b, 1, 0] * off[0] + WR[b, 1, 1] * off[1] + WR[b, 1, 2] * off[2]
    P2 = Wp[b, 2] + WR[b, 2, 0] * off[0] + WR[b, 2, 1] * off[1] + WR[b, 2, 2] * off[2]
    j = b
    while j >= 0:
        p = kt.parent[j]
        # joint axis in world: parent's world rotation times the axis
        a0 = kt.axis[j, 0]
        a1 = kt.axis[j, 1]
        a2 = kt.axis[j, 2]
        if p >= 0:
            w0 = WR[p, 0, 0] * a0 + WR[p, 0, 1] * a1 + WR[p, 0, 2] * a2
            w1 = WR[p, 1, 0] * a0 + WR[p, 1, 1] * a1 + WR[p, 1, 2] * a2
            w2 = WR[p, 2, 0] * a0 + WR[p, 2, 1] * a1 + WR[p, 2, 2] * a2
        else:
            w0, w1, w2 = a0, a1, a2
        if kt.jtype[j] == 1:
            v = (w0, w1, w2)
            row[j] = v[comp]
        else:
            d0, d1, d2 = P0 - Wp[j, 0], P1 - Wp[j, 1], P2 - Wp[j, 2]
            c0 = w1 * d2 - w2 * d1
            c1 = w2 * d0 - w0 * d2
            c2 = w0 * d1 - w1 * d0
            v = (c0, c1, c2)
            row[j] = v[comp]
        j = p


@nb.njit(**_JIT)
def point_bias_acc(kt, ws, WR, b, off, comp):
    """Component ``comp`` of J_dot q_dot for a point of body b (world axes), using the
    qdd = 0 accelerations of the last _bias call (which include +g on the root)."""
    w0, w1, w2 = ws.w[b, 0], ws.w[b, 1], ws.w[b, 2]
    d0, d1, d2 = ws.wd[b, 0], ws.wd[b, 1], ws.wd[b, 2]
    r0, r1, r2 = off[0], off[1], off[2]
    c0 = w1 * r2 - w2 * r1
    c1 = w2 * r0 - w0 * r2
    c2 = w0 * r1 - w1 * r0
    a0 = ws.a[b, 0] + (d1 * r2 - d2 * r1) + (w1 * c2 - w2 * c1)
    a1 = ws.a[b, 1] + (d2 * r0 - d0 * r2) + (w2 * c0 - w0 * c2)
    a2 = ws.a[b, 2] + (d0 * r1 - d1 * r0) + (w0 * c1 - w1 * c0)
    acc = WR[b, comp, 0] * a0 + WR[b, comp, 1] * a1 + WR[b, comp, 2] * a2
    if comp == 2:
        acc -= kt.gravity
    return acc


# ----------------------------------------------------------------------------- small dense solve

@nb.njit(**_JIT)
def _gauss(A, rhs, m, sol):
    """Solve A[:m,:m] sol = rhs[:m] by Gaussian elimination with partial pivoting (in place)."""
    for c in range(m):
        piv = c
        best = abs(A[c, c])
        for r in range(c + 1, m):
            if abs(A[r, c]) > best:
                best = abs(A[r, c])
                piv = r
        if best < 1e-300:
            return False
        if piv != c:
            for k in range(m):
                t = A[c, k]
                A[c, k] = A[piv, k]
                A[piv, k] = t
            t = rhs[c]
            rhs[c] = rhs[piv]
            rhs[piv] = t
        for r in range(c + 1, m):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for k in range(c, m):
                    A[r, k] -= f * A[c, k]
                rhs[r] -= f * rhs[c]
    for r in range(m - 1, -1, -1):
        s = rhs[r]
        for k in range(r + 1, m):
            s -= A[r, k] * sol[k]
        sol[r] = s / A[r, r]
    return True


# ----------------------------------------------------------------------------- one dynamics stage

@nb.njit(**_JIT)
def free_set(mode, n, out):
    """Fill ``out`` with the free coordinate indices for ``mode``; return their count."""
    k = 0
    if mode[M_Y1] == 1:
        out[k] = 0
        k += 1
    if mode[M_Q1] == 1:
        out[k] = 1
        k += 1
    for i in range(2, n):
        out[k] = i
        k += 1
    return k


@nb.njit(**_JIT)
def _free_contact(mode):
    return mode[M_CT] == 1 or mode[M_CH] == 1


@nb.njit(**_JIT)
def _assemble_rows(kt, geo, q, mode, fs, ws, cw, with_bias, stick_attempt, new_pt, new_stop):
    """Constraint rows (cw.J, cw.Jd, cw.phi) and force columns (cw.G) of the active
    contacts and stops; returns their number.  World frames must be in cw.WR/cw.Wp.

    ``stick_attempt`` forces a stick (tangential) row for the free foot, ``new_pt`` /
    ``new_stop`` add a contact point / stop that is not active yet (impacts).
    """
    n = q.shape[0]
    m = 0
    ct = mode[M_CT] == 1 or new_pt == 0
    ch = mode[M_CH] == 1 or new_pt == 1
    stick = stick_attempt or mode[M_FT] == STICK
    Pw = np.empty(3)
    for pt in range(2):
        if not (ct if pt == 0 else ch):
            continue
        off = geo.pts_free[pt]
        point_world(cw.WR, cw.Wp, geo.foot_body, off, Pw)
        point_jac_row(kt, cw.WR, cw.Wp, geo.foot_body, off, 2, cw.J[m])
        cw.Jd[m] = point_bias_acc(kt, ws, cw.WR, geo.foot_body, off, 2) if with_bias else 0.0
        cw.phi[m] = Pw[2] + fs[FS_ROOTZ]
        cw.rows_kind[m] = 0
        cw.rows_pt[m] = pt
        if not stick:
            point_jac_row(kt, cw.WR, cw.Wp, geo.foot_body, off, 1, cw.G[m])
            s = mode[M_FS]
            for j in range(n):
                cw.G[m, j] = cw.J[m, j] - geo.mu_k * s * cw.G[m, j]
        else:
            for j in range(n):
                cw.G[m, j] = cw.J[m, j]
        m += 1
    if stick and (ct or ch):
        ap = mode[M_AP]
        if not (ct if ap == 0 else ch):
            ap = 0 if ct else 1
        off = geo.pts_free[ap]
        point_world(cw.WR, cw.Wp, geo.foot_body, off, Pw)
        point_jac_row(kt, cw.WR, cw.Wp, geo.foot_body, off, 1, cw.J[m])
        cw.Jd[m] = point_bias_acc(kt, ws, cw.WR, geo.foot_body, off, 1) if with_bias else 0.0
        cw.phi[m] = Pw[1] - fs[FS_ANCHOR]
        cw.rows_kind[m] = 1
        cw.rows_pt[m] = ap
        for j in range(n):
            cw.G[m, j] = cw.J[m, j]
        m += 1
    for k in range(geo.n_stops):
        if mode[M_STOP + k] == 1 or k == new_stop:
            j0 = geo.stop_idx[k]
            for j in range(n):
                cw.J[m, j] = 0.0
                cw.G[m, j] = 0.0
            cw.J[m, j0] = 1.0
            cw.G[m, j0] = 1.0
            cw.Jd[m] = 0.0
            cw.phi[m] = q[j0] - geo.stop_lim[k]
            cw.rows_kind[m] = 2 + k
            cw.rows_pt[m] = -1
            m += 1
    return m


@nb.njit(**_JIT)
def _schur_last(A, msz, S):
    """A[k, k] - A[k, :k] A[:k, :k]^-1 A[:k, k] for k = msz - 1 (Gaussian elimination of the
    first k unknowns with partial pivoting on the copy S; A is not changed)."""
    k = msz - 1
    if k == 0:
        return A[0, 0]
    for i in range(msz):
        for j in range(msz):
            S[i, j] = A[i, j]
    for c in range(k):
        piv = c
        for i in range(c + 1, k):
            if abs(S[i, c]) > abs(S[piv, c]):
                piv = i
        if S[piv, c] == 0.0:
            return A[k, k]
        if piv != c:
            for j in range(msz):
                tmp = S[c, j]
                S[c, j] = S[piv, j]
                S[piv, j] = tmp
        for i in range(c + 1, msz):
            f = S[i, c] / S[c, c]
            for j in range(c, msz):
                S[i, j] -= f * S[c, j]
    return S[k, k]


@nb.njit(**_JIT)
def stage(kt, geo, q, qd, tau, mode, fs, ws, cw, free_buf):
    """Accelerations (cw.qdd) and contact forces/powers (cw.forces) for one state and mode.

    Returns False if M restricted to the free coordinates, or the contact system, is singular.
    """
    n = q.shape[0]
    nf = free_set(mode, n, free_buf)
    free = free_buf[:nf]
    _joint_transforms(kt, q, ws.R, ws.ph)
    _bias(kt, q, qd, 1.0, ws)
    _mass_matrix(kt, ws)
    F = cw.forces
    for i in range(F_LEN):
        F[i] = 0.0
    m = 0
    if _free_contact(mode) or geo.n_stops > 0:
        world_frames(kt, ws, cw.WR, cw.Wp)
        m = _assemble_rows(kt, geo, q, mode, fs, ws, cw, True, False, -1, -1)
    alpha = geo.alpha
    sup_slip = mode[M_Y1] == 1
    if not _chol(ws.M, free, ws.L):
        return False
    rhs = ws.rhs
    for i in range(n):
        rhs[i] = tau[i] - ws.b[i] - kt.damping[i] * qd[i]
    p_spring = 0.0
    if geo.stop_k > 0.0:
        # compliant range stops: a one-sided spring-damper that only pushes out of the range
        for k in range(geo.n_stops):
            j0 = geo.stop_idx[k]
            pen = geo.stop_sign[k] * (q[j0] - geo.stop_lim[k])     # < 0 inside the stop
            if pen < 0.0:
                ts = -geo.stop_k * pen - geo.stop_c * geo.stop_sign[k] * qd[j0]
                if ts < 0.0:
                    ts = 0.0
                ts *= geo.stop_sign[k]
                rhs[j0] += ts
                F[F_STOP + k] = ts
                p_spring += ts * qd[j0]
    _chol_solve(ws.L, free, rhs, ws.y, cw.X[0])
    for r in range(m):
        _chol_solve(ws.L, free, cw.G[r], ws.y, cw.X[1 + r])
    if sup_slip:
        for j in range(n):
            cw.G[m, j] = 0.0
        cw.G[m, 0] = -geo.mu_k * mode[M_SS]
        _chol_solve(ws.L, free, cw.G[m], ws.y, cw.X[1 + m])
    msz = m + (1 if sup_slip else 0)
    for r in range(m):
        vel = 0.0
        jx = 0.0
        for j in range(n):
            vel += cw.J[r, j] * qd[j]
            jx += cw.J[r, j] * cw.X[0, j]
        beta = -cw.Jd[r] - 2.0 * alpha * vel - alpha * alpha * cw.phi[r]
        cw.rhsA[r] = beta - jx
        for c in range(msz):
            acc = 0.0
            for j in range(n):
                acc += cw.J[r, j] * cw.X[1 + c, j]
            cw.A[r, c] = acc
    f0z = ws.f[0, 2]
    if sup_slip:
        # N_sup = ar . q_ddot + f0z - sum of the free foot's normal forces
        r = m
        ax = 0.0
        for j in range(n):
            ax += ws.ar[j] * cw.X[0, j]
        cw.rhsA[r] = f0z + ax
        for c in range(msz):
            acc = 0.0
            for j in range(n):
                acc += ws.ar[j] * cw.X[1 + c, j]
            cw.A[r, c] = -acc
        for c in range(m):
            if cw.rows_kind[c] == 0:
                cw.A[r, c] += 1.0
        cw.A[r, m] += 1.0
        # N_sup (1 - ar.M^-1 G_slip) = ...: the kinetic friction of the slip acts back on the
        # normal force through the dynamics; this coefficient (its Schur complement with
        # the other rows) must stay well above 0, else the slipping mode is ill-posed
        # (the support's Painleve case: N grows without bound, or has no solution)
        F[F_SLIPC] = _schur_last(cw.A, msz, cw.S)
    else:
        F[F_SLIPC] = 1.0
    F[F_FSLIPC] = 1.0
    if _free_contact(mode) and mode[M_FT] == SLIP:
        # a slipping free point's row G = J_z - mu_k s J_y: its normal force acts back on
        # itself through the friction; J_z M^-1 G^T relative to the frictionless J_z M^-1 J_z^T
        # must stay well above 0 (else the free foot's Painleve case)
        for r in range(m):
            if cw.rows_kind[r] == 0:
                _chol_solve(ws.L, free, cw.J[r], ws.y, cw.Y)
                a0 = 0.0
                for j in range(n):
                    a0 += cw.J[r, j] * cw.Y[j]
                if a0 > 0.0 and cw.A[r, r] / a0 < F[F_FSLIPC]:
                    F[F_FSLIPC] = cw.A[r, r] / a0
    if msz > 0:
        if not _gauss(cw.A, cw.rhsA, msz, cw.sol):
            return False
    qdd = cw.qdd
    for j in range(n):
        acc = cw.X[0, j]
        for c in range(msz):
            acc += cw.X[1 + c, j] * cw.sol[c]
        qdd[j] = acc
    Nfree = 0.0
    for r in range(m):
        kind = cw.rows_kind[r]
        lam = cw.sol[r]
        if kind == 0:
            pt = cw.rows_pt[r]
            F[F_LN + pt] = lam
            Nfree += lam
            if mode[M_FT] == SLIP:
                F[F_LT + pt] = -geo.mu_k * mode[M_FS] * lam
        elif kind == 1:
            F[F_LT + cw.rows_pt[r]] += lam
        else:
            F[F_STOP + kind - 2] = lam
    ar_q = 0.0
    for j in range(n):
        ar_q += ws.ar[j] * qdd[j]
    Nsup = ar_q + f0z - Nfree
    F[F_NSUP] = Nsup
    for c0 in range(2):
        react = ws.b[c0] + kt.damping[c0] * qd[c0] - tau[c0]
        for j in range(n):
            react += ws.M[c0, j] * qdd[j]
        for r in range(msz):
            react -= cw.G[r, c0] * cw.sol[r]
        if c0 == 0:
            F[F_FSUP] = react if mode[M_Y1] == 0 else -geo.mu_k * mode[M_SS] * Nsup
        else:
            F[F_TAU1] = react if mode[M_Q1] == 0 else 0.0
    if mode[M_Q1] == 0:
        if geo.pivot_is_toe:
            nh = -F[F_TAU1] / geo.foot_len
            F[F_NHEEL] = nh
            F[F_NTOE] = Nsup - nh
        else:
            nt = F[F_TAU1] / geo.foot_len
            F[F_NTOE] = nt
            F[F_NHEEL] = Nsup - nt
    elif geo.pivot_is_toe:
        F[F_NTOE] = Nsup
    else:
        F[F_NHEEL] = Nsup
    # powers: sliding friction (<= 0), constraint drift work, stop work
    pf = 0.0
    pc = 0.0
    ps = 0.0
    if sup_slip:
        pf += F[F_FSUP] * qd[0]
    for r in range(m):
        kind = cw.rows_kind[r]
        lam = cw.sol[r]
        vel = 0.0
        for j in range(n):
            vel += cw.J[r, j] * qd[j]
        if kind == 0:
            pc += lam * vel
            if mode[M_FT] == SLIP:
                pt = cw.rows_pt[r]
                vt = _point_vel(kt, cw, geo.foot_body, geo.pts_free[pt], 1, qd)
                pf += F[F_LT + pt] * vt
        elif kind == 1:
            pc += lam * vel
        else:
            ps += lam * vel
    F[F_PFRIC] = pf
    F[F_PCON] = pc
    F[F_PSTOP] = ps + p_spring
    return True


@nb.njit(**_JIT)
def _point_vel(kt, cw, b, off, comp, qd):
    n = qd.shape[0]
    row = cw.adv[28, :n]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, comp, row)
    v = 0.0
    for j in range(n):
        v += row[j] * qd[j]
    return v


# ----------------------------------------------------------------------------- impact

@nb.njit(**_JIT)
def impact(kt, geo, q, qd, mode, fs, new_pt, lock_coord, new_stop, stick_attempt, ws, cw, free_buf, books):
    """Perfectly plastic impact (restitution 0) on ``qd`` in place; returns the free foot's
    tangential state afterwards (STICK or SLIP), or -1 if singular.

    Every active contact row and the new one (a free-foot point ``new_pt``, a coordinate
    ``lock_coord`` (0 y1, 1 q1) being locked, or a stop ``new_stop``) gets zero velocity
    from an impulse.  The free foot's tangential impulse is first tried sticking; if it
    would leave the static cone (|P_t| > mu_s sum P_n) the foot slides with the kinetic
    impulse -mu_k s P_n, s the sign of the pre-impact slip velocity.  ``stick_attempt`` 2
    forces sticking without the cone check: at a slip reversal the slip velocity is
    already ~0, the impulse is round-off, and the next force check decides.  The kinetic energy
    lost is added to books[B_IMPACT] (or books[B_STOPIMP] when only a stop is hit).
    """
    n = q.shape[0]
    nf = free_set(mode, n, free_buf)
    free = free_buf[:nf]
    _joint_transforms(kt, q, ws.R, ws.ph)
    _mass_matrix(kt, ws)
    world_frames(kt, ws, cw.WR, cw.Wp)
    KE0 = 0.0
    for i in range(n):
        for j in range(n):
            KE0 += 0.5 * qd[i] * ws.M[i, j] * qd[j]
    if not _chol(ws.M, free, ws.L):
        return -1
    any_contact = mode[M_CT] == 1 or mode[M_CH] == 1 or new_pt >= 0
    want_stick = stick_attempt > 0 or (new_pt >= 0 and not (mode[M_CT] == 1 or mode[M_CH] == 1)) \
        or mode[M_FT] == STICK
    result = STICK if want_stick else SLIP
    forced_stick = False
    if new_pt >= 0 and not (mode[M_CT] == 1 or mode[M_CH] == 1):
        mode[M_AP] = new_pt
    m = 0
    for attempt in range(6):
        any_contact = mode[M_CT] == 1 or mode[M_CH] == 1 or new_pt >= 0
        sliding_now = any_contact and not want_stick
        if sliding_now and result == SLIP and stick_attempt > 0:
            # sign of the pre-impact slip velocity of the stick point
            ap = mode[M_AP]
            vt = _point_vel(kt, cw, geo.foot_body, geo.pts_free[ap], 1, qd)
            mode[M_FS] = 1 if vt > 0.0 else -1
        saved_ft = mode[M_FT]
        mode[M_FT] = STICK if want_stick else SLIP
        m = _assemble_rows(kt, geo, q, mode, fs, ws, cw, False, want_stick and any_contact, new_pt, new_stop)
        mode[M_FT] = saved_ft
        if lock_coord >= 0:
            for j in range(n):
                cw.J[m, j] = 0.0
                cw.G[m, j] = 0.0
            cw.J[m, lock_coord] = 1.0
            cw.G[m, lock_coord] = 1.0
            cw.rows_kind[m] = -1
            cw.rows_pt[m] = -1
            m += 1
        for r in range(m):
            _chol_solve(ws.L, free, cw.G[r], ws.y, cw.X[1 + r])
        for r in range(m):
            v = 0.0
            for j in range(n):
                v += cw.J[r, j] * qd[j]
            cw.rhsA[r] = -v
            for c in range(m):
                acc = 0.0
                for j in range(n):
                    acc += cw.J[r, j] * cw.X[1 + c, j]
                cw.A[r, c] = acc
        if m > 0 and not _gauss(cw.A, cw.rhsA, m, cw.sol):
            return -1
        # unilateral: an existing contact or stop that would pull separates instead
        worst = -1
        wval = -TOL_P
        for r in range(m):
            kind = cw.rows_kind[r]
            if kind == 0 and cw.rows_pt[r] != new_pt and cw.sol[r] < wval:
                worst = r
                wval = cw.sol[r]
            elif kind >= 2 and kind - 2 != new_stop and geo.stop_sign[kind - 2] * cw.sol[r] < wval:
                worst = r
                wval = geo.stop_sign[kind - 2] * cw.sol[r]
        if worst >= 0 and mode[M_HOLD] == 0:     # held: bilateral (see advance())
            kind = cw.rows_kind[worst]
            if kind == 0:
                pt = cw.rows_pt[worst]
                mode[M_CT + pt] = 0
                if mode[M_AP] == pt:
                    mode[M_AP] = 1 - pt
            else:
                mode[M_STOP + kind - 2] = 0
            continue
        if want_stick and any_contact and stick_attempt != 2 and not forced_stick:
            pn = 0.0
            pt_ = 0.0
            for r in range(m):
                if cw.rows_kind[r] == 0:
                    pn += cw.sol[r]
                elif cw.rows_kind[r] == 1:
                    pt_ = cw.sol[r]
            if abs(pt_) > geo.mu_s * max(pn, 0.0):
                want_stick = False
                result = SLIP
                continue
        if not want_stick and any_contact and not forced_stick:
            # A sliding impulse must not reverse the slip: if the post-impact slip velocity
            # has the opposite sign, kinetic friction would have stopped the slip inside
            # the impact, so the impact ends sticking (and no energy is created).
            ap = mode[M_AP] if (mode[M_CT + mode[M_AP]] == 1 or new_pt == mode[M_AP]) else 1 - mode[M_AP]
            row = cw.adv[28, :n]
            point_jac_row(kt, cw.WR, cw.Wp, geo.foot_body, geo.pts_free[ap], 1, row)
            vt_post = 0.0
            for j in range(n):
                dq = 0.0
                for c in range(m):
                    dq += cw.X[1 + c, j] * cw.sol[c]
                vt_post += row[j] * (qd[j] + dq)
            if mode[M_FS] * vt_post < -1e-12:
                want_stick = True
                forced_stick = True
                result = STICK
                continue
        break
    any_contact = mode[M_CT] == 1 or mode[M_CH] == 1 or new_pt >= 0
    for j in range(n):
        acc = 0.0
        for c in range(m):
            acc += cw.X[1 + c, j] * cw.sol[c]
        qd[j] += acc
    KE1 = 0.0
    for i in range(n):
        for j in range(n):
            KE1 += 0.5 * qd[i] * ws.M[i, j] * qd[j]
    if new_stop >= 0 and new_pt < 0 and lock_coord < 0:
        books[B_STOPIMP] += KE0 - KE1
    else:
        books[B_IMPACT] += KE0 - KE1
    if any_contact:
        mode[M_FT] = result
        if result == STICK:
            # anchor the stick row where the point is now
            Pw = np.empty(3)
            point_world(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[mode[M_AP]], Pw)
            fs[FS_ANCHOR] = Pw[1]
    if new_pt >= 0:
        mode[M_CT + new_pt] = 1
    if new_stop >= 0:
        mode[M_STOP + new_stop] = 1
    return result


# ----------------------------------------------------------------------------- events

# event kinds recorded in the event buffer
EV_TOUCHDOWN, EV_LIFTOFF, EV_FREE_SLIP, EV_FREE_STICK, EV_SUP_POINT, EV_SUP_FLAT = 1, 2, 3, 4, 5, 6
EV_SUP_SLIP, EV_SUP_STICK, EV_STOP_HIT, EV_STOP_RELEASE, EV_INCONSISTENT = 7, 8, 9, 10, 11
EV_SUP_PULL, EV_SUP_PRESS = 12, 13
#: what an inconsistent_contact event's argument says
INCONSISTENT_DETAIL = ("no consistent free-foot mode: held", "transition cycle at one instant: held",
                       "support slip blew up: stuck", "ill-posed support slip: stuck",
                       "events accumulating (Zeno): held for the rest of the step")
ZENO_EVENTS = 10    # events in one step after which the contact mode is held for the rest of it
EVENT_NAMES = {EV_TOUCHDOWN: "touchdown", EV_LIFTOFF: "liftoff", EV_FREE_SLIP: "free_slip",
               EV_FREE_STICK: "free_stick", EV_SUP_POINT: "support_point", EV_SUP_FLAT: "support_flat",
               EV_SUP_SLIP: "support_slip", EV_SUP_STICK: "support_stick", EV_STOP_HIT: "stop_hit",
               EV_STOP_RELEASE: "stop_release", EV_INCONSISTENT: "inconsistent_contact",
               EV_SUP_PULL: "support_pull", EV_SUP_PRESS: "support_press"}
# return codes of advance()
R_DONE, R_EXCHANGE, R_REPIVOT, R_SUP_LIFTOFF, R_FALL_LINK, R_FALL_HEAD, R_NONFINITE, R_SINGULAR, R_EVENTS = \
    0, 1, 2, 3, 4, 5, 6, 7, 8
N_EVCAND = 5 + MAX_STOPS
TOL_F = 1e-9        # N: force thresholds (a contact force of -1e-9 N is still zero)
TOL_G = 1e-11       # m, m/s, rad: event location tolerance
TOL_P = 1e-9        # N s: an impulse of -1e-9 N s is round-off, not a pull
SLIP_C_MIN = 0.25   # the least F_SLIPC of a well-posed support slip (walks: 0.77-3.5; Painleve: <= 0)
V_WILD = 1e4        # rad/s, m/s: a rate no interval of a slipping support may reach (an ill-posed slip)
EVBUF = 64


@nb.njit(**_JIT)
def _record(ev, evn, kind, arg, t):
    i = evn[0]
    if i < ev.shape[0]:
        ev[i, 0] = kind
        ev[i, 1] = arg
        ev[i, 2] = t
        evn[0] = i + 1


@nb.njit(**_JIT)
def _point_zv(kt, cw, b, off, qd, rootz, out):
    """(world z [m], z velocity [m/s], y velocity [m/s]) of a body point; frames in cw."""
    n = qd.shape[0]
    P = cw.adv[27, :3]
    point_world(cw.WR, cw.Wp, b, off, P)
    row = cw.adv[26, :n]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, 2, row)
    vz = 0.0
    for j in range(n):
        vz += row[j] * qd[j]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, 1, row)
    vy = 0.0
    for j in range(n):
        vy += row[j] * qd[j]
    out[0] = P[2] + rootz
    out[1] = vz
    out[2] = vy


@nb.njit(**_JIT)
def _event_values(kt, geo, q, qd, mode, fs, ws, cw, g, gd, is_pos):
    """Event functions g (they cross from >= 0 to < 0 at the event), derivatives gd, kind flag."""
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, cw.WR, cw.Wp)
    rootz = fs[FS_ROOTZ]
    zv = cw.adv[30, :3]
    for c in range(N_EVCAND):
        g[c] = np.inf
        gd[c] = 0.0
        is_pos[c] = 1
    for pt in range(2):
        if mode[M_CT + pt] == 0:
            _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, rootz, zv)
            g[pt] = zv[0]
            gd[pt] = zv[1]
    if mode[M_Q1] == 1:
        other = 1 if geo.pivot_is_toe else 0
        _point_zv(kt, cw, geo.sup_body, geo.pts_sup[other], qd, rootz, zv)
        g[2] = zv[0]
        gd[2] = zv[1]
    if mode[M_Y1] == 1:
        g[3] = mode[M_SS] * qd[0]
        is_pos[3] = 0
    if _free_contact(mode) and mode[M_FT] == SLIP:
        ap = mode[M_AP]
        if mode[M_CT + ap] == 0:
            ap = 1 - ap
        _point_zv(kt, cw, geo.foot_body, geo.pts_free[ap], qd, rootz, zv)
        g[4] = mode[M_FS] * zv[2]
        is_pos[4] = 0
    for k in range(geo.n_stops if geo.stop_k == 0.0 else 0):
        if mode[M_STOP + k] == 0:
            j0 = geo.stop_idx[k]
            g[5 + k] = geo.stop_sign[k] * (q[j0] - geo.stop_lim[k])
            gd[5 + k] = geo.stop_sign[k] * qd[j0]


@nb.njit(**_JIT)
def _hermite_root(g0, d0, g1, d1, h):
    """Fraction in [0, 1] where the cubic Hermite interpolant of g crosses zero (bisection)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        s = 0.5 * (lo + hi)
        s2 = s * s
        s3 = s2 * s
        val = (2 * s3 - 3 * s2 + 1) * g0 + (s3 - 2 * s2 + s) * h * d0 + (-2 * s3 + 3 * s2) * g1 + (s3 - s2) * h * d1
        if val > 0.0:
            lo = s
        else:
            hi = s
    return 0.5 * (lo + hi)


@nb.njit(**_JIT)
def _hermite(g0, d0, g1, d1, h, s):
    s2 = s * s
    s3 = s2 * s
    return (2 * s3 - 3 * s2 + 1) * g0 + (s3 - 2 * s2 + s) * h * d0 + (-2 * s3 + 3 * s2) * g1 + (s3 - s2) * h * d1


@nb.njit(**_JIT)
def _touchdown_root(g0, d0, g1, d1, h):
    """Fraction in [0, 1] of the touchdown of a sole point whose separation g goes from
    g0 >= 0 to g1 < 0 over the step (cubic Hermite interpolant).  A point that starts on
    the floor (g0 = 0) while separating (d0 > 0) first rises: its touchdown is where it
    comes back down, not at the start, so a lift-off is never answered by a touchdown at
    zero separation (the one-instant chatter of the model card)."""
    if g0 > 0.0:
        return _hermite_root(g0, d0, g1, d1, h)
    if d0 <= 0.0:
        return 0.0
    prev = 0.0
    up = False
    for k in range(1, 33):
        sk = k / 32.0
        v = _hermite(g0, d0, g1, d1, h, sk)
        if v > 0.0:
            up = True
        elif up:
            lo, hi = prev, sk
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                if _hermite(g0, d0, g1, d1, h, mid) > 0.0:
                    lo = mid
                else:
                    hi = mid
            return 0.5 * (lo + hi)
        prev = sk
    return 0.0


@nb.njit(**_JIT)
def _fall_check(kt, geo, cw, rootz):
    """R_FALL_LINK if a link point other than a sole point is below the floor, R_FALL_HEAD
    if the head top is below the configured height, else R_DONE.  Frames in cw."""
    P = np.empty(3)
    for c in range(geo.check_body.shape[0]):
        point_world(cw.WR, cw.Wp, geo.check_body[c], geo.check_off[c], P)
        if P[2] + rootz < 0.0:
            return R_FALL_LINK
    point_world(cw.WR, cw.Wp, geo.head_body, geo.head_off, P)
    if P[2] + rootz < geo.fall_head_z:
        return R_FALL_HEAD
    return R_DONE


@nb.njit(**_JIT)
def _resting_and_pressing(kt, geo, q, qd, ws, cw, body, off, rootz):
    """True if a sole point not in contact lies on the floor (z, z_dot ~ 0) while the
    current accelerations (cw.qdd) would push it into the floor: the mode without
    that contact is inconsistent and the contact must be active."""
    zv = cw.adv[31, :3]
    _point_zv(kt, cw, body, off, qd, rootz, zv)
    if zv[0] > 1e-9 or zv[1] > 1e-9:
        return False
    n = q.shape[0]
    row = np.empty(n)
    point_jac_row(kt, cw.WR, cw.Wp, body, off, 2, row)
    az = point_bias_acc(kt, ws, cw.WR, body, off, 2)
    for j in range(n):
        az += row[j] * cw.qdd[j]
    return az < 0.0


@nb.njit(**_JIT)
def _point_acc(kt, geo, ws, cw, body, off, comp, qdd):
    n = qdd.shape[0]
    row = cw.adv[29, :n]
    point_jac_row(kt, cw.WR, cw.Wp, body, off, comp, row)
    a = point_bias_acc(kt, ws, cw.WR, body, off, comp)
    for j in range(n):
        a += row[j] * qdd[j]
    return a


@nb.njit(**_JIT)
def _free_consistent(kt, geo, q, qd, mode, fs, ws, cw, F):
    """Is the free foot's contact mode consistent with the last stage (forces in F,
    accelerations in cw.qdd, frames current)?  Normal forces must push, a stick must
    stay in the static cone, a slip that starts from rest must accelerate along its
    sign, and a released point lying on the floor must not accelerate into it."""
    rootz = fs[FS_ROOTZ]
    zv = np.empty(3)
    nsum = 0.0
    for pt in range(2):
        if mode[M_CT + pt] == 1:
            if F[F_LN + pt] < -TOL_F:
                return False
            nsum += F[F_LN + pt]
        elif mode[M_JUSTLEFT] == 0:
            point_world(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[pt], zv)
            if zv[2] + rootz > 1e-9:
                continue            # clear of the floor: nothing to check (cheap test first)
            _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, rootz, zv)
            if zv[0] <= 1e-9 and zv[1] <= 1e-9:
                if _point_acc(kt, geo, ws, cw, geo.foot_body, geo.pts_free[pt], 2, cw.qdd) < -1e-9:
                    return False
    if not _free_contact(mode):
        return True
    if mode[M_FT] == STICK:
        lt = F[F_LT] + F[F_LT + 1]
        return abs(lt) <= geo.mu_s * nsum + TOL_F
    if F[F_FSLIPC] < SLIP_C_MIN:
        return False            # an ill-posed slip (see stage)
    ap = mode[M_AP] if mode[M_CT + mode[M_AP]] == 1 else 1 - mode[M_AP]
    _point_zv(kt, cw, geo.foot_body, geo.pts_free[ap], qd, rootz, zv)
    if abs(zv[2]) > 1e-9:
        return mode[M_FS] * zv[2] > 0.0
    return mode[M_FS] * _point_acc(kt, geo, ws, cw, geo.foot_body, geo.pts_free[ap], 1, cw.qdd) >= -1e-9


@nb.njit(**_JIT)
def _select_free_mode(kt, geo, q, qd, mode, fs, ws, cw, free_buf, tau):
    """Set the free foot's contact points and stick/slip state to the first consistent
    candidate: the current points first, then with one point released, then with resting
    points added, then none; for each, stick, then slip in either direction.  Falls back
    to releasing every point if none is consistent (the next touchdown re-impacts)."""
    rootz = fs[FS_ROOTZ]
    zv = np.empty(3)
    resting = np.zeros(2, dtype=np.int64)
    for pt in range(2):
        if mode[M_CT + pt] == 1:
            resting[pt] = 1
        else:
            _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, rootz, zv)
            resting[pt] = 1 if (zv[0] <= 1e-9 and zv[1] <= 1e-9 and mode[M_JUSTLEFT] == 0) else 0
    cur = mode[M_CT] + 2 * mode[M_CH]
    # candidate point sets as bitmasks (toe = 1, heel = 2), current first
    cands = np.empty(5, dtype=np.int64)
    nc = 0
    cands[nc] = cur
    nc += 1
    for c in (3, 1, 2):
        if c != cur and (c & 1 == 0 or resting[0] == 1) and (c & 2 == 0 or resting[1] == 1):
            cands[nc] = c
            nc += 1
    cands[nc] = 0
    nc += 1
    save = mode.copy()
    anchor0 = fs[FS_ANCHOR]
    Pw = np.empty(3)
    for ci in range(nc):
        c = cands[ci]
        for tstate in range(3):        # 0 stick, 1 slip +1, 2 slip -1
            if c == 0 and tstate > 0:
                break
            for i in range(mode.shape[0]):
                mode[i] = save[i]
            mode[M_CT] = 1 if c & 1 else 0
            mode[M_CH] = 1 if c & 2 else 0
            if c != 0:
                if mode[M_CT + mode[M_AP]] == 0:
                    mode[M_AP] = 0 if mode[M_CT] == 1 else 1
                if tstate == 0:
                    mode[M_FT] = STICK
                    if save[M_FT] != STICK or save[M_AP] != mode[M_AP] or (save[M_CT] + save[M_CH]) == 0:
                        _joint_transforms(kt, q, ws.R, ws.ph)
                        world_frames(kt, ws, cw.WR, cw.Wp)
                        point_world(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[mode[M_AP]], Pw)
                        fs[FS_ANCHOR] = Pw[1]
                else:
                    mode[M_FT] = SLIP
                    mode[M_FS] = 1 if tstate == 1 else -1
            else:
                mode[M_FT] = 0
            if not stage(kt, geo, q, qd, tau, mode, fs, ws, cw, free_buf):
                continue
            world_frames(kt, ws, cw.WR, cw.Wp)
            if _free_consistent(kt, geo, q, qd, mode, fs, ws, cw, cw.forces):
                return True
            fs[FS_ANCHOR] = anchor0
    # Nothing consistent: rigid contact with Coulomb friction has no solution here (the
    # Painleve paradox).  Keep the current mode (a contact is then held bilaterally for
    # this step) rather than chatter between release and re-impact; the caller records it.
    for i in range(mode.shape[0]):
        mode[i] = save[i]
    fs[FS_ANCHOR] = anchor0
    return False


@nb.njit(**_JIT)
def _force_checks(geo, mode, fs, F, ev, evn, t, kt, q, qd, ws, cw, free_buf_tau):
    """Force-decided transitions at the current state; returns (changed, python_code).

    Besides the force conditions, a released sole point lying on the floor whose
    acceleration would take it below the floor is put back in contact (the
    complementarity of contact force and separation acceleration), which keeps the
    mode selection consistent when a transition changes the torques (and so avoids
    lift-off/touch-down chatter within one step).
    """
    if mode[M_HOLD] == 1:
        return False, R_DONE
    world_frames(kt, ws, cw.WR, cw.Wp)
    rootz = fs[FS_ROOTZ]
    if mode[M_Q1] == 1:
        other = 1 if geo.pivot_is_toe else 0
        if _resting_and_pressing(kt, geo, q, qd, ws, cw, geo.sup_body, geo.pts_sup[other], rootz):
            # the other sole point comes down on the floor (it may still be approaching):
            # a plastic impact locks the pivot, so that its kinetic energy is booked
            if impact(kt, geo, q, qd, mode, fs, -1, 1, -1, 0, ws, cw, free_buf_tau[0], free_buf_tau[2]) < 0:
                return False, R_SINGULAR
            mode[M_Q1] = 0
            qd[1] = 0.0
            _record(ev, evn, EV_SUP_FLAT, 1, t)
            return True, R_DONE
    # free foot: keep its contact mode only while it is consistent; otherwise pick
    # the first consistent one of the candidates (complementarity by enumeration)
    if not _free_consistent(kt, geo, q, qd, mode, fs, ws, cw, F):
        old_ct, old_ch, old_ft = mode[M_CT], mode[M_CH], mode[M_FT]
        found = _select_free_mode(kt, geo, q, qd, mode, fs, ws, cw, free_buf_tau[0], free_buf_tau[1])
        # the candidates' stages overwrote the workspace: recompute this state's stage
        stage(kt, geo, q, qd, free_buf_tau[1], mode, fs, ws, cw, free_buf_tau[0])
        world_frames(kt, ws, cw.WR, cw.Wp)
        if not found:
            _record(ev, evn, EV_INCONSISTENT, 0, t)
            F = cw.forces
            if _free_contact(mode) and mode[M_FT] == SLIP and F[F_FSLIPC] < SLIP_C_MIN:
                # the held mode is an ill-posed slip: the foot sticks instead, by a plastic
                # tangential impulse (an impact without collision), held for this instant
                mode[M_HOLD] = 1
                if impact(kt, geo, q, qd, mode, fs, -1, -1, -1, 2, ws, cw, free_buf_tau[0], free_buf_tau[2]) < 0:
                    return False, R_SINGULAR
                mode[M_FT] = STICK
                _record(ev, evn, EV_FREE_STICK, mode[M_AP], t)
                return True, R_DONE
        for pt in range(2):
            before = old_ct if pt == 0 else old_ch
            after = mode[M_CT + pt]
            if before == 0 and after == 1:
                _record(ev, evn, EV_TOUCHDOWN, pt, t)
            elif before == 1 and after == 0:
                _record(ev, evn, EV_LIFTOFF, pt, t)
        if _free_contact(mode) and mode[M_FT] != old_ft and old_ft != 0:
            _record(ev, evn, EV_FREE_SLIP if mode[M_FT] == SLIP else EV_FREE_STICK, mode[M_FS], t)
        if not _free_contact(mode):
            mode[M_FT] = 0
        if found:
            return True, R_DONE
    # support foot
    if F[F_NSUP] < -TOL_F:
        if not geo.rooted:
            return False, R_SUP_LIFTOFF
        # The paper's rooted support (Eq. 15) stays on the floor while its normal force
        # pulls: held, recorded.  Friction needs a pressing foot, so a pulled support
        # does not start to slip, and one that was slipping sticks (a plastic impulse
        # on y1, as at a slip reversal).
        if mode[M_PULL] == 0:
            mode[M_PULL] = 1
            _record(ev, evn, EV_SUP_PULL, 0, t)
        if mode[M_Y1] == 1:
            if not _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf_tau[0], free_buf_tau[2], ev, evn, t):
                return False, R_SINGULAR
            return True, R_DONE
    elif mode[M_PULL] == 1:
        mode[M_PULL] = 0
        _record(ev, evn, EV_SUP_PRESS, 0, t)
    if mode[M_Y1] == 1 and F[F_SLIPC] < SLIP_C_MIN:
        # the slipping mode is ill-posed here (the support's Painleve case, F_SLIPC): the
        # foot sticks by a plastic tangential impulse (an impact without collision)
        if not _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf_tau[0], free_buf_tau[2], ev, evn, t):
            return False, R_SINGULAR
        _record(ev, evn, EV_INCONSISTENT, 3, t)
        return True, R_DONE
    # a pulled flat support is held flat: rocking onto a sole point needs the foot to press
    # (held at one point, the other would be driven into the floor and put back at once)
    if mode[M_Q1] == 0 and mode[M_PULL] == 0:
        n_near = F[F_NHEEL] if geo.pivot_is_toe else F[F_NTOE]
        n_pivot = F[F_NTOE] if geo.pivot_is_toe else F[F_NHEEL]
        if n_near < -TOL_F:
            mode[M_Q1] = 1
            _record(ev, evn, EV_SUP_POINT, 0 if geo.pivot_is_toe else 1, t)
            return True, R_DONE
        if n_pivot < -TOL_F:
            return False, R_REPIVOT
    if mode[M_Y1] == 0 and mode[M_PULL] == 0 and mode[M_SLIPBLOCK] == 0 and \
            abs(F[F_FSUP]) > geo.mu_s * F[F_NSUP] + TOL_F:
        mode[M_Y1] = 1
        mode[M_SS] = -1 if F[F_FSUP] > 0 else 1
        _record(ev, evn, EV_SUP_SLIP, mode[M_SS], t)
        return True, R_DONE
    for k in range(geo.n_stops):
        if mode[M_STOP + k] == 1 and geo.stop_sign[k] * F[F_STOP + k] < -TOL_F:
            mode[M_STOP + k] = 0
            _record(ev, evn, EV_STOP_RELEASE, k, t)
            return True, R_DONE
    return False, R_DONE


#: simulation.integrator codes (Geo.integrator)
INT_RK4, INT_EULER, INT_HEUN = 0, 1, 2
INTEGRATORS = {"rk4": INT_RK4, "semi_implicit_euler": INT_EULER, "heun": INT_HEUN}
INT_STAGES = {INT_RK4: 4, INT_EULER: 1, INT_HEUN: 2}


@nb.njit(**_JIT)
def _integrate_rest(kt, geo, q0, v0, k1q, k1v, p1, tau, mode, fs, h, ws, cw, free_buf, kq, kv, qo, vo, pw):
    """One step of length h [s] from (q0, v0) given the first stage (k1 = (q_dot, q_ddot)
    and its powers p1 at the start state); the result in (qo, vo), the step's energy
    books (input, viscous, friction, constraint, stop work [J]) in pw.

    The scheme is ``geo.integrator``:

    * RK4 (4 stages): the books are the same quadrature of the stage powers.
    * Semi-implicit (symplectic) Euler (1 stage): v1 = v0 + h a(q0, v0), q1 = q0 + h v1.
      Its books are the discrete work of the scheme: the input and viscous work on the
      step's mean velocity (v0 + v1) / 2 (the velocity whose product with the impulse
      h M a is the kinetic-energy change, to O(h^2) per step), the contact and stop
      powers of the start forces.
    * Heun (2 stages, explicit trapezoid): the trapezoid of the two stage powers.
    """
    n = q0.shape[0]
    if geo.integrator == INT_EULER:
        for i in range(n):
            vo[i] = v0[i] + h * k1v[i]
            qo[i] = q0[i] + h * vo[i]
        pin = 0.0
        pv = 0.0
        for i in range(n):
            vm = 0.5 * (v0[i] + vo[i])
            pin += tau[i] * vm
            pv += kt.damping[i] * v0[i] * vo[i]
        pw[0] = h * pin
        pw[1] = h * pv
        for c in range(2, 5):
            pw[c] = h * p1[c]
        return True
    if geo.integrator == INT_HEUN:
        for i in range(n):
            qo[i] = q0[i] + h * k1q[i]
            vo[i] = v0[i] + h * k1v[i]
        pws = cw.adv[22:26, :5]
        if not stage(kt, geo, qo, vo, tau, mode, fs, ws, cw, free_buf):
            return False
        _stage_powers(kt, vo, tau, cw.forces, pws[1])
        h2 = 0.5 * h
        for i in range(n):
            qo[i] = q0[i] + h2 * (k1q[i] + vo[i])
            vo[i] = v0[i] + h2 * (k1v[i] + cw.qdd[i])
        for c in range(5):
            pw[c] = h2 * (p1[c] + pws[1, c])
        return True
    for i in range(n):
        kq[0, i] = k1q[i]
        kv[0, i] = k1v[i]
    pws = cw.adv[22:26, :5]
    for c in range(5):
        pws[0, c] = p1[c]
    cvec = (0.0, 0.5, 0.5, 1.0)
    for s in range(1, 4):
        hh = cvec[s] * h
        for i in range(n):
            qo[i] = q0[i] + hh * kq[s - 1, i]
            vo[i] = v0[i] + hh * kv[s - 1, i]
        if not stage(kt, geo, qo, vo, tau, mode, fs, ws, cw, free_buf):
            return False
        _stage_powers(kt, vo, tau, cw.forces, pws[s])
        for i in range(n):
            kq[s, i] = vo[i]
            kv[s, i] = cw.qdd[i]
    h6 = h / 6.0
    for i in range(n):
        qo[i] = q0[i] + h6 * (kq[0, i] + 2.0 * kq[1, i] + 2.0 * kq[2, i] + kq[3, i])
        vo[i] = v0[i] + h6 * (kv[0, i] + 2.0 * kv[1, i] + 2.0 * kv[2, i] + kv[3, i])
    for c in range(5):
        pw[c] = h6 * (pws[0, c] + 2.0 * pws[1, c] + 2.0 * pws[2, c] + pws[3, c])
    return True


@nb.njit(**_JIT)
def _stage_powers(kt, v, tau, F, out):
    pin = 0.0
    pv = 0.0
    for i in range(v.shape[0]):
        pin += tau[i] * v[i]
        pv += kt.damping[i] * v[i] * v[i]
    out[0] = pin
    out[1] = pv
    out[2] = -F[F_PFRIC]
    out[3] = F[F_PCON]
    out[4] = F[F_PSTOP]


@nb.njit(**_JIT)
def _cache_hit(cw, q, qd, mode):
    if cw.gvalid[0] == 0:
        return False
    for i in range(q.shape[0]):
        if q[i] != cw.gq[i] or qd[i] != cw.gqd[i]:
            return False
    for i in range(mode.shape[0]):
        if mode[i] != cw.gmode[i]:
            return False
    return True


@nb.njit(**_JIT)
def _cache_store(cw, q, qd, mode, g, d):
    for i in range(q.shape[0]):
        cw.gq[i] = q[i]
        cw.gqd[i] = qd[i]
    for i in range(mode.shape[0]):
        cw.gmode[i] = mode[i]
    for c in range(g.shape[0]):
        cw.gcache[c] = g[c]
        cw.dcache[c] = d[c]
    cw.gvalid[0] = 1


@nb.njit(**_JIT)
def _both_free_points_down(kt, geo, q, qd, fs, ws, cw):
    """Both free sole points on the floor (within 1e-6 m), neither separating (z_dot <= 1e-9)."""
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, cw.WR, cw.Wp)
    zv = cw.adv[31, :3]
    for pt in range(2):
        _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, fs[FS_ROOTZ], zv)
        if zv[0] > 1e-6 or zv[1] > 1e-9:
            return False
    return True


@nb.njit(**_JIT)
def _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, ev, evn, t):
    """The slipping support sticks by a plastic tangential impulse on y1 (as at a slip
    reversal) and may not slip again before time advances; False if singular."""
    if impact(kt, geo, q, qd, mode, fs, -1, 0, -1, 0, ws, cw, free_buf, books) < 0:
        return False
    mode[M_Y1] = 0
    mode[M_SLIPBLOCK] = 1
    qd[0] = 0.0
    _record(ev, evn, EV_SUP_STICK, 0, t)
    return True


@nb.njit(**_JIT)
def _hold(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books):
    """Hold the contact mode (M_HOLD).  With the free foot rocking on the floor (each sole
    point's plastic impact releasing the other, which hits again at once or ever sooner: a
    Zeno sequence of impulses), take its limit, the foot on both points, as one bilateral
    plastic impact (held: no point released), which only dissipates.  False if singular."""
    mode[M_HOLD] = 1
    if _both_free_points_down(kt, geo, q, qd, fs, ws, cw):
        mode[M_CT] = 1
        mode[M_CH] = 1
        if mode[M_FT] == AIR:
            mode[M_FT] = STICK
        if impact(kt, geo, q, qd, mode, fs, -1, -1, -1, 1, ws, cw, free_buf, books) < 0:
            return False
    return True


@nb.njit(**_JIT)
def _new_instant(cw, mode):
    """Time advanced: forget the modes visited and the holds of the last instant."""
    mode[M_SLIPBLOCK] = 0
    mode[M_HOLD] = 0
    cw.visn[0] = 0


@nb.njit(**_JIT)
def _visit(cw, mode):
    """Remember ``mode`` as visited at this instant; True if it was visited already (a cycle
    of transitions).  The hold flags are not part of the comparison."""
    m = mode.shape[0]
    for v in range(cw.visn[0]):
        same = True
        for i in range(m):
            if i != M_SLIPBLOCK and i != M_HOLD and cw.vis[v, i] != mode[i]:
                same = False
                break
        if same:
            return True
    k = cw.visn[0]
    if k < MAX_VISITED:
        for i in range(m):
            cw.vis[k, i] = mode[i]
        cw.visn[0] = k + 1
    return False


@nb.njit(**_JIT)
def _pull_books(books, F, h):
    """Add an interval of length h [s] whose start-state support normal force is F[F_NSUP]."""
    if F[F_NSUP] < -TOL_F:
        books[B_PULLT] += h
        books[B_PULLI] -= F[F_NSUP] * h
        if F[F_NSUP] < books[B_PULLMIN]:
            books[B_PULLMIN] = F[F_NSUP]


@nb.njit(**_JIT)
def _note_releases(ct0, ch0, mode, ev, evn, t):
    """Record the contact points an impact released (their impulse would have pulled)."""
    if ct0 == 1 and mode[M_CT] == 0:
        _record(ev, evn, EV_LIFTOFF, 0, t)
    if ch0 == 1 and mode[M_CH] == 0:
        _record(ev, evn, EV_LIFTOFF, 1, t)
    if (ct0 == 1 or ch0 == 1) and mode[M_CT] == 0 and mode[M_CH] == 0:
        mode[M_FT] = 0


@nb.njit(**_JIT)
def advance(kt, geo, q, qd, tau, mode, fs, dt, ws, cw, free_buf, books, ev, evn, forces_out):
    """Advance the hybrid system by up to ``dt`` [s] under constant ``tau``, in place.

    Returns (code, time used [s]).  R_DONE: the whole dt was integrated.  Other codes
    stop early at the time used, for the caller (:class:`biped_sim.plant.Plant`) to act:
    R_EXCHANGE (the free foot just stuck: a support exchange is possible), R_REPIVOT
    (the flat support foot wants to rock on its other sole point), R_SUP_LIFTOFF (the
    support's normal force would pull), falls, a non-finite state (the last finite
    state is kept) or a singular system.  Events inside the step are located to
    TOL_G and recorded in ``ev`` (kind, arg, time from the call start).
    """
    n = q.shape[0]
    t = 0.0
    A = cw.adv
    q0, v0, k1q, k1v = A[0, :n], A[1, :n], A[2, :n], A[3, :n]
    p1 = A[4, :5]
    kq = A[5:9, :n]
    kv = A[9:13, :n]
    q1, v1 = A[13, :n], A[14, :n]
    pw = A[15, :5]
    g0, d0, g1, d1 = A[16, :N_EVCAND], A[17, :N_EVCAND], A[18, :N_EVCAND], A[19, :N_EVCAND]
    gp, gdp = A[20, :N_EVCAND], A[21, :N_EVCAND]
    # the floor level of each free sole point's event in this interval: 0, or its start
    # height when it starts below (a Baumgarte-corrected drift of a released point), so
    # that a point released on the floor must move down from where it is to touch down
    base = A[32, :N_EVCAND]
    ispos = cw.advi
    _new_instant(cw, mode)
    zeno = False
    for _event in range(16):
        remaining = dt - t
        if remaining <= 1e-15:
            break
        if _event >= ZENO_EVENTS and not zeno:
            # events accumulating inside one step (a rocking or slip-stick sequence whose
            # events come ever closer, e.g. 19 ns apart): hold the contact mode for the rest
            # of the step, taking the limit where both free sole points are down
            zeno = True
            _record(ev, evn, EV_INCONSISTENT, 4, t)
            if not _hold(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books):
                return R_SINGULAR, t
        if mode[M_HOLD] == 0 and _visit(cw, mode):
            # an event at this same instant led back to a mode already visited here
            _record(ev, evn, EV_INCONSISTENT, 1, t)
            if not _hold(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books):
                return R_SINGULAR, t
        # first stage and the force-decided transitions at the start state
        for _it in range(12):
            for i in range(n):
                if (i == 0 and mode[M_Y1] == 0) or (i == 1 and mode[M_Q1] == 0):
                    qd[i] = 0.0
            if not stage(kt, geo, q, qd, tau, mode, fs, ws, cw, free_buf):
                return R_SINGULAR, t
            changed, code = _force_checks(geo, mode, fs, cw.forces, ev, evn, t, kt, q, qd, ws, cw,
                                          (free_buf, tau, books))
            if code != R_DONE:
                return code, t
            if not changed:
                break
            if _visit(cw, mode):
                mode[M_HOLD] = 1
                _record(ev, evn, EV_INCONSISTENT, 1, t)
        for i in range(F_LEN):
            forces_out[i] = cw.forces[i]
        for i in range(n):
            q0[i] = q[i]
            v0[i] = qd[i]
            k1q[i] = qd[i]
            k1v[i] = cw.qdd[i]
        _stage_powers(kt, qd, tau, cw.forces, p1)
        # the event functions at the start state: the end of the last step's when nothing
        # changed since (same q, q_dot and mode, compared exactly), else computed
        if _cache_hit(cw, q0, v0, mode):
            for c in range(N_EVCAND):
                g0[c] = cw.gcache[c]
                d0[c] = cw.dcache[c]
        else:
            _event_values(kt, geo, q0, v0, mode, fs, ws, cw, g0, d0, ispos)
        for c in range(N_EVCAND):
            base[c] = 0.0
        for c in range(2):
            if g0[c] < 0.0 and math.isfinite(g0[c]):
                base[c] = g0[c]
                g0[c] = 0.0
        h = remaining
        if not _integrate_rest(kt, geo, q0, v0, k1q, k1v, p1, tau, mode, fs, h, ws, cw, free_buf, kq, kv, q1, v1, pw):
            return R_SINGULAR, t
        finite = True
        for i in range(n):
            if not (math.isfinite(q1[i]) and math.isfinite(v1[i]) and abs(v1[i]) < V_WILD):
                finite = False
        if not finite:
            if mode[M_Y1] == 1 and mode[M_SLIPBLOCK] == 0:
                # A slipping support whose interval blows up: with the kinetic friction fed
                # back through its own normal force the slipping mode is ill-posed (the
                # support's Painleve case).  It sticks instead, by a plastic tangential
                # impulse at the start of the interval, and the interval is redone.
                for i in range(n):
                    q[i] = q0[i]
                    qd[i] = v0[i]
                if not _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, ev, evn, t):
                    return R_SINGULAR, t
                _record(ev, evn, EV_INCONSISTENT, 2, t)
                continue
            if mode[M_Y1] == 1 or not math.isfinite(v1[0]):
                return R_NONFINITE, t
            wild = False
            for i in range(n):
                if not (math.isfinite(q1[i]) and math.isfinite(v1[i])):
                    wild = True
            if wild:
                return R_NONFINITE, t
        _event_values(kt, geo, q1, v1, mode, fs, ws, cw, g1, d1, ispos)
        g1_end = A[33, :N_EVCAND]      # the end values as computed (for the cache)
        for c in range(N_EVCAND):
            g1_end[c] = g1[c]
            g1[c] -= base[c]
        # earliest triggered event
        best = -1
        bfrac = 2.0
        for c in range(N_EVCAND):
            if not (g1[c] < 0.0 and math.isfinite(g1[c])):
                continue
            if ispos[c] == 1:
                if c < 2 and g1[c] > -TOL_G and g0[c] <= 0.0:
                    continue            # a point resting on the floor after lift-off
                if c < 2:
                    frac = _touchdown_root(g0[c], d0[c], g1[c], d1[c], h)
                else:
                    frac = 0.0 if g0[c] <= 0.0 else _hermite_root(g0[c], d0[c], g1[c], d1[c], h)
            else:
                frac = g0[c] / (g0[c] - g1[c]) if g0[c] > 0.0 else 1.0
            if frac < bfrac:
                bfrac = frac
                best = c
        if best < 0:
            # "airborne" (the support-exchange rule) means clear of the floor, not a
            # momentary release: both free sole points above the clearance
            if mode[M_CT] == 0 and mode[M_CH] == 0 and min(g1[0], g1[1]) > geo.clearance:
                mode[M_AIRBORNE] = 1
                mode[M_JUSTLEFT] = 0
            for i in range(n):
                q[i] = q1[i]
                qd[i] = v1[i]
            for c in range(5):
                books[c] += pw[c]
            _pull_books(books, forces_out, h)
            t += h
            _new_instant(cw, mode)
            if zeno:
                mode[M_HOLD] = 1
            _cache_store(cw, q, qd, mode, g1_end, d1)
            continue
        # locate the event: refine the fraction by re-integrating from the step start
        he = bfrac * h
        lo, hi = 0.0, h
        for _r in range(8):
            if he <= 0.0:
                for i in range(n):
                    q1[i] = q0[i]
                    v1[i] = v0[i]
                for c in range(5):
                    pw[c] = 0.0
                break
            if not _integrate_rest(kt, geo, q0, v0, k1q, k1v, p1, tau, mode, fs, he, ws, cw, free_buf, kq, kv,
                             q1, v1, pw):
                return R_SINGULAR, t
            _event_values(kt, geo, q1, v1, mode, fs, ws, cw, gp, gdp, ispos)
            ge = gp[best] - base[best]
            if abs(ge) < TOL_G or ispos[best] == 0:
                break
            if ge > 0.0:
                lo = he
            else:
                hi = he
            # Newton on the position event, kept inside the bracket
            nxt = he - ge / gdp[best] if gdp[best] != 0.0 else 0.5 * (lo + hi)
            if not (lo < nxt < hi):
                nxt = 0.5 * (lo + hi)
            he = nxt
        for i in range(n):
            q[i] = q1[i]
            qd[i] = v1[i]
        for c in range(5):
            books[c] += pw[c]
        _pull_books(books, forces_out, max(he, 0.0))
        t += max(he, 0.0)
        if he > 0.0:
            _new_instant(cw, mode)
            if zeno:
                mode[M_HOLD] = 1
        # apply the transition
        ct0, ch0 = mode[M_CT], mode[M_CH]
        if best < 2:
            stick_try = 0 if (_free_contact(mode) and mode[M_FT] == SLIP) else 1
            res = impact(kt, geo, q, qd, mode, fs, best, -1, -1, stick_try, ws, cw, free_buf, books)
            if res < 0:
                return R_SINGULAR, t
            mode[M_JUSTLEFT] = 0
            _record(ev, evn, EV_TOUCHDOWN, best, t)
            if res == STICK and _free_contact(mode) and (mode[M_AIRBORNE] == 1 or not geo.need_airborne):
                return R_EXCHANGE, t
        elif best == 2:
            if impact(kt, geo, q, qd, mode, fs, -1, 1, -1, 0, ws, cw, free_buf, books) < 0:
                return R_SINGULAR, t
            mode[M_Q1] = 0
            qd[1] = 0.0
            _record(ev, evn, EV_SUP_FLAT, 0, t)
        elif best == 3:
            if impact(kt, geo, q, qd, mode, fs, -1, 0, -1, 0, ws, cw, free_buf, books) < 0:
                return R_SINGULAR, t
            mode[M_Y1] = 0
            qd[0] = 0.0
            _record(ev, evn, EV_SUP_STICK, 0, t)
        elif best == 4:
            res = impact(kt, geo, q, qd, mode, fs, -1, -1, -1, 2, ws, cw, free_buf, books)
            if res < 0:
                return R_SINGULAR, t
            if res == STICK and _free_contact(mode):
                _record(ev, evn, EV_FREE_STICK, mode[M_AP], t)
                if mode[M_AIRBORNE] == 1 or not geo.need_airborne:
                    return R_EXCHANGE, t
        else:
            k = best - 5
            if impact(kt, geo, q, qd, mode, fs, -1, -1, k, 0, ws, cw, free_buf, books) < 0:
                return R_SINGULAR, t
            _record(ev, evn, EV_STOP_HIT, k, t)
        _note_releases(ct0, ch0, mode, ev, evn, t)
    if dt - t > 1e-15:
        return R_EVENTS, t
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, cw.WR, cw.Wp)
    return _fall_check(kt, geo, cw, fs[FS_ROOTZ]), t
