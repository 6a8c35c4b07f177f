"""Event functions of the hybrid step and their roots: each g crosses from >= 0 to < 0
at its event (a touchdown, a support point coming down, a slip reversing, a rigid stop
hit); the crossing is located on the cubic Hermite interpolant of the interval.  Also
the fall check, the resting-point check of the force-decided transitions, and the cache
of the event values at the end of the last interval."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..kernel import _JIT
from .frames import _point_acc, _point_zv, frames_at, point_row
from .layout import (A_CHKZV, A_EVZV, FS_ROOTZ, G_FREE, G_FREE_SLIP, G_SUP_POINT, G_SUP_SLIP, M_AP, M_CT,
                     M_FS, M_Q1, M_SS, M_Y1, N_EVCAND, R_DONE, R_FALL_HEAD, R_FALL_LINK, ST_EVALS, _free_slipping)
from .stops import stop_event_values


@nb.njit(**_JIT)
def _event_values(kt, geo, q, qd, mode, fs, ws, cw, g, gd, is_pos, slopes=True):
    """Event functions g (they cross from >= 0 to < 0 at the event), derivatives gd, kind flag
    (is_pos 1: a position, located on the Hermite interpolant; 0: a velocity, linearly),
    in the slots G_* (np.inf where the event cannot happen in this mode).

    ``slopes`` False leaves the slopes of the sole points' heights (G_FREE, G_FREE + 1,
    G_SUP_POINT) NaN, to be computed by :func:`_event_slope` only for an event that triggers:
    a height is one point, its slope a walk down the point's chain, and most intervals
    trigger nothing (the same numbers either way, from the same frames)."""
    cw.stats[ST_EVALS] += 1.0
    frames_at(kt, q, ws, cw)
    rootz = fs[FS_ROOTZ]
    zv = cw.adv[A_EVZV, :3]
    for c in range(N_EVCAND):
        g[c] = np.inf
        gd[c] = 0.0
        is_pos[c] = 1
    for pt in range(2):
        if mode[M_CT + pt] == 0:
            if slopes:
                _point_zv(kt, cw, geo.foot_body, geo.pts_free[pt], qd, rootz, zv)
                g[G_FREE + pt] = zv[0]
                gd[G_FREE + pt] = zv[1]
            else:
                g[G_FREE + pt] = point_row(cw.WR, cw.Wp, geo.foot_body, geo.pts_free[pt], 2) + rootz
                gd[G_FREE + pt] = np.nan
    if mode[M_Q1] == 1:
        other = 1 if geo.pivot_is_toe else 0
        if slopes:
            _point_zv(kt, cw, geo.sup_body, geo.pts_sup[other], qd, rootz, zv)
            g[G_SUP_POINT] = zv[0]
            gd[G_SUP_POINT] = zv[1]
        else:
            g[G_SUP_POINT] = point_row(cw.WR, cw.Wp, geo.sup_body, geo.pts_sup[other], 2) + rootz
            gd[G_SUP_POINT] = np.nan
    if mode[M_Y1] == 1:
        g[G_SUP_SLIP] = mode[M_SS] * qd[0]
        is_pos[G_SUP_SLIP] = 0
    if _free_slipping(mode):
        ap = mode[M_AP]
        if mode[M_CT + ap] == 0:
            ap = 1 - ap
        _point_zv(kt, cw, geo.foot_body, geo.pts_free[ap], qd, rootz, zv)
        g[G_FREE_SLIP] = mode[M_FS] * zv[2]
        is_pos[G_FREE_SLIP] = 0
    stop_event_values(geo, q, qd, mode, g, gd)


@nb.njit(**_JIT)
def _event_slope(kt, geo, q, qd, fs, ws, cw, c, gd):
    """Fill gd[c], the slope [m/s] of the height event c (G_FREE + pt or G_SUP_POINT) at the
    state (q, q_dot), if :func:`_event_values` left it NaN (``slopes`` False)."""
    if not math.isnan(gd[c]):
        return
    frames_at(kt, q, ws, cw)
    zv = cw.adv[A_EVZV, :3]
    if c == G_SUP_POINT:
        other = 1 if geo.pivot_is_toe else 0
        _point_zv(kt, cw, geo.sup_body, geo.pts_sup[other], qd, fs[FS_ROOTZ], zv)
    else:
        _point_zv(kt, cw, geo.foot_body, geo.pts_free[c - G_FREE], qd, fs[FS_ROOTZ], zv)
    gd[c] = zv[1]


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
    """The cubic Hermite interpolant of g (values g0, g1, slopes d0, d1 over h [s]) at fraction s."""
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
    if the head top is below the configured height, else R_DONE.  Frames in cw.  Only the
    heights are needed: :func:`point_world`'s z row, the same sum."""
    for c in range(geo.check_body.shape[0]):
        if point_row(cw.WR, cw.Wp, geo.check_body[c], geo.check_off[c], 2) + rootz < 0.0:
            return R_FALL_LINK
    if point_row(cw.WR, cw.Wp, geo.head_body, geo.head_off, 2) + rootz < geo.fall_head_z:
        return R_FALL_HEAD
    return R_DONE


@nb.njit(**_JIT)
def _resting_and_pressing(kt, geo, q, qd, ws, cw, body, off, rootz):
    """True if a sole point not in contact lies on the floor (z, z_dot ~ 0) while the
    current accelerations (cw.qdd) would push it into the floor: the mode without
    that contact is inconsistent and the contact must be active."""
    if point_row(cw.WR, cw.Wp, body, off, 2) + rootz > 1e-9:
        return False            # clear of the floor (the cheap test first: the same height)
    zv = cw.adv[A_CHKZV, :3]
    _point_zv(kt, cw, body, off, qd, rootz, zv)
    if zv[0] > 1e-9 or zv[1] > 1e-9:
        return False
    return _point_acc(kt, geo, ws, cw, body, off, 2, cw.qdd) < 0.0


@nb.njit(**_JIT)
def _cache_hit(cw, q, qd, mode):
    """The cached event values are this state's (q, q_dot and mode equal, compared exactly)."""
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
    """Cache the event values g, d of the state (q, q_dot, mode)."""
    # in locals before the loops (see kernel.Record)
    gq, gqd, gmode, gcache, dcache = cw.gq, cw.gqd, cw.gmode, cw.gcache, cw.dcache
    for i in range(q.shape[0]):
        gq[i] = q[i]
        gqd[i] = qd[i]
    for i in range(mode.shape[0]):
        gmode[i] = mode[i]
    for c in range(g.shape[0]):
        gcache[c] = g[c]
        dcache[c] = d[c]
    cw.gvalid[0] = 1

