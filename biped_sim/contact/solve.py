"""The contact solve of one dynamics stage: the constraint rows of the active contacts and
stops, and the accelerations and forces that satisfy them (Eq. 15 with the rows of the
package docstring), by Cholesky of M on the free coordinates and a small dense solve."""

from __future__ import annotations

import numba as nb

from ..crba import mass_matrix_world
from ..kernel import _JIT
from ..ltl import ltl, ltl_solve
from ..rnea import bias_world
from .frames import _point_vel, frames_at, point_bias_acc, point_jac_row, point_world
from .layout import (A_RWP, F_FSLIPC, F_FSUP, F_LEN, F_LN, F_LT, F_NHEEL, F_NSUP, F_NTOE, F_PCON, F_PFRIC, F_PSTOP,
                     F_SLIPC, F_STOP, F_TAU1, FS_ANCHOR, FS_ROOTZ, M_AP, M_CH, M_CT, M_FS, M_FT, M_Q1, M_SS,
                     M_Y1, NO_POINT, NO_STOP, ROW_NORMAL, ROW_STOP, ROW_TANGENT, SLIP, ST_STAGES, STICK, _free_contact,
                     _free_slipping, free_set)
from .stops import stop_forces, stop_rows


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
def _assemble_rows(kt, geo, q, mode, fs, ws, cw, with_bias, stick_attempt, new_pt, new_stop):
    """Constraint rows (cw.J, cw.Jd, cw.phi) and force columns (cw.G) of the active
    contacts and stops; returns their number.  World frames must be in cw.WR/cw.Wp.

    ``stick_attempt`` forces a stick (tangential) row for the free foot, ``new_pt`` /
    ``new_stop`` add a contact point / stop that is not active yet (impacts).
    """
    n = q.shape[0]
    # in locals before the loops (see kernel.Record)
    G, J, Jd, phi, rows_kind, rows_pt, WR, Wp = cw.G, cw.J, cw.Jd, cw.phi, cw.rows_kind, cw.rows_pt, cw.WR, cw.Wp
    mu_k, foot_body, pts_free = geo.mu_k, geo.foot_body, geo.pts_free
    m = 0
    ct = mode[M_CT] == 1 or new_pt == 0
    ch = mode[M_CH] == 1 or new_pt == 1
    stick = stick_attempt or mode[M_FT] == STICK
    Pw = cw.adv[A_RWP, :3]
    for pt in range(2):
        if not (ct if pt == 0 else ch):
            continue
        off = pts_free[pt]
        point_world(WR, Wp, foot_body, off, Pw)
        point_jac_row(kt, WR, Wp, foot_body, off, 2, J[m])
        Jd[m] = point_bias_acc(kt, ws, WR, foot_body, off, 2) if with_bias else 0.0
        phi[m] = Pw[2] + fs[FS_ROOTZ]
        rows_kind[m] = ROW_NORMAL
        rows_pt[m] = pt
        if not stick:
            point_jac_row(kt, WR, Wp, foot_body, off, 1, G[m])
            s = mode[M_FS]
            for j in range(n):
                G[m, j] = J[m, j] - mu_k * s * G[m, j]
        else:
            for j in range(n):
                G[m, j] = J[m, j]
        m += 1
    if stick and (ct or ch):
        ap = mode[M_AP]
        if not (ct if ap == 0 else ch):
            ap = 0 if ct else 1
        off = pts_free[ap]
        point_world(WR, Wp, foot_body, off, Pw)
        point_jac_row(kt, WR, Wp, foot_body, off, 1, J[m])
        Jd[m] = point_bias_acc(kt, ws, WR, foot_body, off, 1) if with_bias else 0.0
        phi[m] = Pw[1] - fs[FS_ANCHOR]
        rows_kind[m] = ROW_TANGENT
        rows_pt[m] = ap
        for j in range(n):
            G[m, j] = J[m, j]
        m += 1
    return stop_rows(geo, q, mode, new_stop, cw, m)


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
    # in locals before the loops (see kernel.Record)
    X, G, J, Jd, phi, A, rhsA, sol, S, Y = cw.X, cw.G, cw.J, cw.Jd, cw.phi, cw.A, cw.rhsA, cw.sol, cw.S, cw.Y
    rows_kind, rows_pt = cw.rows_kind, cw.rows_pt
    M, b, ar, damping = ws.M, ws.b, ws.ar, kt.damping
    mu_k = geo.mu_k
    cw.stats[ST_STAGES] += 1.0
    nf = free_set(mode, n, free_buf)
    free = free_buf[:nf]
    frames_at(kt, q, ws, cw)
    mass_matrix_world(kt, cw.WR, cw.Wp, ws)
    bias_world(kt, q, qd, cw.WR, cw.Wp, ws)
    F = cw.forces
    for i in range(F_LEN):
        F[i] = 0.0
    m = 0
    if _free_contact(mode) or geo.n_stops > 0:
        m = _assemble_rows(kt, geo, q, mode, fs, ws, cw, True, False, NO_POINT, NO_STOP)
    alpha = geo.alpha
    sup_slip = mode[M_Y1] == 1
    if not ltl(kt, M, free, ws):
        return False
    rhs = ws.rhs
    for i in range(n):
        rhs[i] = tau[i] - b[i] - damping[i] * qd[i]
    p_spring = stop_forces(geo, q, qd, rhs, F)
    ltl_solve(ws, free, rhs, X[0])
    for r in range(m):
        ltl_solve(ws, free, G[r], X[1 + r])
    if sup_slip:
        for j in range(n):
            G[m, j] = 0.0
        G[m, 0] = -mu_k * mode[M_SS]
        ltl_solve(ws, free, G[m], X[1 + m])
    msz = m + (1 if sup_slip else 0)
    for r in range(m):
        vel = 0.0
        jx = 0.0
        for j in range(n):
            vel += J[r, j] * qd[j]
            jx += J[r, j] * X[0, j]
        beta = -Jd[r] - 2.0 * alpha * vel - alpha * alpha * phi[r]
        rhsA[r] = beta - jx
        for c in range(msz):
            acc = 0.0
            for j in range(n):
                acc += J[r, j] * X[1 + c, j]
            A[r, c] = acc
    f0z = ws.f[0, 2]
    if sup_slip:
        # N_sup = ar . q_ddot + f0z - sum of the free foot's normal forces
        r = m
        ax = 0.0
        for j in range(n):
            ax += ar[j] * X[0, j]
        rhsA[r] = f0z + ax
        for c in range(msz):
            acc = 0.0
            for j in range(n):
                acc += ar[j] * X[1 + c, j]
            A[r, c] = -acc
        for c in range(m):
            if rows_kind[c] == ROW_NORMAL:
                A[r, c] += 1.0
        A[r, m] += 1.0
        # N_sup (1 - ar.M^-1 G_slip) = ...: the kinetic friction of the slip acts back on the
        # normal force through the dynamics; this coefficient (its Schur complement with
        # the other rows) must stay well above 0, else the slipping mode is ill-posed
        # (the support's Painleve case: N grows without bound, or has no solution)
        F[F_SLIPC] = _schur_last(A, msz, S)
    else:
        F[F_SLIPC] = 1.0
    F[F_FSLIPC] = 1.0
    if _free_slipping(mode):
        # a slipping free point's row G = J_z - mu_k s J_y: its normal force acts back on
        # itself through the friction; J_z M^-1 G^T relative to the frictionless J_z M^-1 J_z^T
        # must stay well above 0 (else the free foot's Painleve case)
        for r in range(m):
            if rows_kind[r] == ROW_NORMAL:
                ltl_solve(ws, free, J[r], Y)
                a0 = 0.0
                for j in range(n):
                    a0 += J[r, j] * Y[j]
                if a0 > 0.0 and A[r, r] / a0 < F[F_FSLIPC]:
                    F[F_FSLIPC] = A[r, r] / a0
    if msz > 0:
        if not _gauss(A, rhsA, msz, sol):
            return False
    qdd = cw.qdd
    for j in range(n):
        acc = X[0, j]
        for c in range(msz):
            acc += X[1 + c, j] * sol[c]
        qdd[j] = acc
    Nfree = 0.0
    for r in range(m):
        kind = rows_kind[r]
        lam = sol[r]
        if kind == ROW_NORMAL:
            pt = rows_pt[r]
            F[F_LN + pt] = lam
            Nfree += lam
            if mode[M_FT] == SLIP:
                F[F_LT + pt] = -mu_k * mode[M_FS] * lam
        elif kind == ROW_TANGENT:
            F[F_LT + rows_pt[r]] += lam
        else:
            F[F_STOP + kind - ROW_STOP] = lam
    ar_q = 0.0
    for j in range(n):
        ar_q += ar[j] * qdd[j]
    Nsup = ar_q + f0z - Nfree
    F[F_NSUP] = Nsup
    for c0 in range(2):
        react = b[c0] + damping[c0] * qd[c0] - tau[c0]
        for j in range(n):
            react += M[c0, j] * qdd[j]
        for r in range(msz):
            react -= G[r, c0] * sol[r]
        if c0 == 0:
            F[F_FSUP] = react if mode[M_Y1] == 0 else -mu_k * mode[M_SS] * Nsup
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
        kind = rows_kind[r]
        lam = sol[r]
        vel = 0.0
        for j in range(n):
            vel += J[r, j] * qd[j]
        if kind == ROW_NORMAL:
            pc += lam * vel
            if mode[M_FT] == SLIP:
                pt = rows_pt[r]
                vt = _point_vel(kt, cw, geo.foot_body, geo.pts_free[pt], 1, qd)
                pf += F[F_LT + pt] * vt
        elif kind == ROW_TANGENT:
            pc += lam * vel
        else:
            ps += lam * vel
    F[F_PFRIC] = pf
    F[F_PCON] = pc
    F[F_PSTOP] = ps + p_spring
    return True

