"""Perfectly plastic impacts: a sole point landing, a support coordinate locking, a stop
hit, or a slip stopped by a tangential impulse; and the holds of the contact mode that
end with one (the support sticking, the rocking free foot taken flat)."""

from __future__ import annotations

import numba as nb
import numpy as np

from ..crba import mass_matrix_world
from ..kernel import _JIT
from ..ltl import ltl, ltl_solve
from .frames import _point_vel, _point_zv, frames_at, point_jac_row, point_world
from .layout import (A_CHKZV, A_VROW, AIR, B_IMPACT, B_STOPIMP, EV_SUP_STICK, FS_ANCHOR, FS_ROOTZ, LOCK_Y1,
                     M_AP, M_CH, M_CT, M_FS, M_FT, M_HOLD, M_Q1, M_SLIPBLOCK, M_STOP, M_Y1, NO_LOCK, NO_POINT,
                     NO_STOP, ROW_LOCK, ROW_NORMAL, ROW_STOP, ROW_TANGENT, SLIP, STICK, TANG_FORCE_STICK,
                     TANG_MODE, TANG_TRY_STICK, TOL_P, _record, free_set)
from .solve import _assemble_rows, _gauss


@nb.njit(**_JIT)
def impact(kt, geo, q, qd, mode, fs, new_pt, lock_coord, new_stop, stick_attempt, ws, cw, free_buf, books):
    """Perfectly plastic impact (restitution 0) on ``qd`` in place; returns the free foot's
    tangential state afterwards (STICK or SLIP), or -1 if singular.

    Every active contact row and the new one (a free-foot point ``new_pt``, a coordinate
    ``lock_coord`` (0 y1, 1 q1) being locked, or a stop ``new_stop``) gets zero velocity
    from an impulse.  The free foot's tangential impulse is first tried sticking; if it
    would leave the static cone (|P_t| > mu_s sum P_n) the foot slides with the kinetic
    impulse -mu_k s P_n, s the sign of the pre-impact slip velocity.  ``stick_attempt``
    TANG_TRY_STICK tries sticking whatever the mode says; TANG_FORCE_STICK forces sticking
    without the cone check: at a slip reversal the slip velocity is
    already ~0, the impulse is round-off, and the next force check decides.  The kinetic energy
    lost is added to books[B_IMPACT] (or books[B_STOPIMP] when only a stop is hit).
    """
    n = q.shape[0]
    nf = free_set(mode, n, free_buf)
    free = free_buf[:nf]
    frames_at(kt, q, ws, cw)
    mass_matrix_world(kt, cw.WR, cw.Wp, ws)
    KE0 = 0.0
    for i in range(n):
        for j in range(n):
            KE0 += 0.5 * qd[i] * ws.M[i, j] * qd[j]
    if not ltl(kt, ws.M, free, ws):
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
        if lock_coord != NO_LOCK:
            for j in range(n):
                cw.J[m, j] = 0.0
                cw.G[m, j] = 0.0
            cw.J[m, lock_coord] = 1.0
            cw.G[m, lock_coord] = 1.0
            cw.rows_kind[m] = ROW_LOCK
            cw.rows_pt[m] = -1
            m += 1
        for r in range(m):
            ltl_solve(ws, free, cw.G[r], cw.X[1 + r])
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
            if kind == ROW_NORMAL and cw.rows_pt[r] != new_pt and cw.sol[r] < wval:
                worst = r
                wval = cw.sol[r]
            elif kind >= ROW_STOP and kind - ROW_STOP != new_stop and \
                    geo.stop_sign[kind - ROW_STOP] * cw.sol[r] < wval:
                worst = r
                wval = geo.stop_sign[kind - ROW_STOP] * cw.sol[r]
        if worst >= 0 and mode[M_HOLD] == 0:     # held: bilateral (see advance())
            kind = cw.rows_kind[worst]
            if kind == ROW_NORMAL:
                pt = cw.rows_pt[worst]
                mode[M_CT + pt] = 0
                if mode[M_AP] == pt:
                    mode[M_AP] = 1 - pt
            else:
                mode[M_STOP + kind - ROW_STOP] = 0
            continue
        if want_stick and any_contact and stick_attempt != TANG_FORCE_STICK and not forced_stick:
            pn = 0.0
            pt_ = 0.0
            for r in range(m):
                if cw.rows_kind[r] == ROW_NORMAL:
                    pn += cw.sol[r]
                elif cw.rows_kind[r] == ROW_TANGENT:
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
            row = cw.adv[A_VROW, :n]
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
    if new_stop != NO_STOP and new_pt == NO_POINT and lock_coord == NO_LOCK:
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


@nb.njit(**_JIT)
def _both_free_points_down(kt, geo, q, qd, fs, ws, cw):
    """Both free sole points on the floor (within 1e-6 m), neither separating (z_dot <= 1e-9)."""
    frames_at(kt, q, ws, cw)
    zv = cw.adv[A_CHKZV, :3]
    for pt in range(2):
        _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, fs[FS_ROOTZ], zv)
        if zv[0] > 1e-6 or zv[1] > 1e-9:
            return False
    return True


@nb.njit(**_JIT)
def _lock_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, coord):
    """Lock the support coordinate ``coord`` by a plastic impact: LOCK_Y1 (q[0]) stops its
    slip, LOCK_Q1 (q[1]) brings the pivoting foot down flat; the locked rate is then 0
    exactly.  False if singular."""
    if impact(kt, geo, q, qd, mode, fs, NO_POINT, coord, NO_STOP, TANG_MODE, ws, cw, free_buf, books) < 0:
        return False
    mode[M_Y1 if coord == LOCK_Y1 else M_Q1] = 0
    qd[coord] = 0.0
    return True


@nb.njit(**_JIT)
def _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, ev, evn, t):
    """The slipping support sticks by a plastic tangential impulse on y1 (as at a slip
    reversal) and may not slip again before time advances; False if singular."""
    if not _lock_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, LOCK_Y1):
        return False
    mode[M_SLIPBLOCK] = 1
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
        if impact(kt, geo, q, qd, mode, fs, NO_POINT, NO_LOCK, NO_STOP, TANG_TRY_STICK, ws, cw, free_buf, books) < 0:
            return False
    return True

