"""The free foot's contact mode decided by complementarity: a mode is kept while it is
consistent with its own stage (forces push, sticks stay in the cone, slips go their way,
resting points do not accelerate into the floor), else the first consistent candidate is
taken by enumeration; and the bookkeeping of the modes visited at one instant."""

from __future__ import annotations

import numba as nb
import numpy as np

from ..kernel import _JIT
from .frames import _point_acc, _point_zv, frames_at, point_row, point_world
from .layout import (A_FCZV, F_FSLIPC, F_LN, F_LT, FS_ANCHOR, FS_ROOTZ, M_AP, M_CH, M_CT, M_FS, M_FT, M_HOLD,
                     M_JUSTLEFT, M_SLIPBLOCK, MAX_VISITED, SLIP, SLIP_C_MIN, STICK, TOL_F, _free_contact)
from .solve import stage


@nb.njit(**_JIT)
def _free_consistent(kt, geo, q, qd, mode, fs, ws, cw, F):
    """Is the free foot's contact mode consistent with the last stage (forces in F,
    accelerations in cw.qdd, frames current)?  Normal forces must push, a stick must
    stay in the static cone, a slip that starts from rest must accelerate along its
    sign, and a released point lying on the floor must not accelerate into it."""
    rootz = fs[FS_ROOTZ]
    zv = cw.adv[A_FCZV, :3]
    nsum = 0.0
    for pt in range(2):
        if mode[M_CT + pt] == 1:
            if F[F_LN + pt] < -TOL_F:
                return False
            nsum += F[F_LN + pt]
        elif mode[M_JUSTLEFT] == 0:
            if point_row(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[pt], 2) + rootz > 1e-9:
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
                        frames_at(kt, q, ws, cw)
                        point_world(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[mode[M_AP]], Pw)
                        fs[FS_ANCHOR] = Pw[1]
                else:
                    mode[M_FT] = SLIP
                    mode[M_FS] = 1 if tstate == 1 else -1
            else:
                mode[M_FT] = 0
            if not stage(kt, geo, q, qd, tau, mode, fs, ws, cw, free_buf):
                continue
            frames_at(kt, q, ws, cw)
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

