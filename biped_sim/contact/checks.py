"""The force-decided transitions at the start of an interval: with the stage's forces at
the current state, a contact that would pull is released, a stick outside the friction
cone starts to slip, a resting point pressed into the floor is put back in contact (each
change taken one at a time, the stage redone by the caller); and the books of the pulled
support and the liftoffs an impact caused."""

from __future__ import annotations

import numba as nb

from ..kernel import _JIT
from .events import _resting_and_pressing
from .frames import frames_at
from .impact import _lock_support, _stick_support, impact
from .layout import (B_PULLI, B_PULLMIN, B_PULLT, EV_FREE_SLIP, EV_FREE_STICK, EV_INCONSISTENT, EV_LIFTOFF,
                     EV_STOP_RELEASE, EV_SUP_FLAT, EV_SUP_POINT, EV_SUP_PRESS, EV_SUP_PULL, EV_SUP_SLIP,
                     EV_TOUCHDOWN, F_FSLIPC, F_FSUP, F_NHEEL, F_NSUP, F_NTOE, F_SLIPC, F_STOP, FS_ROOTZ,
                     INC_ILL_POSED_SLIP, INC_NO_FREE_MODE, LOCK_Q1, M_AP, M_CH, M_CT, M_FS, M_FT, M_HOLD,
                     M_PULL, M_Q1, M_SLIPBLOCK, M_SS, M_STOP, M_Y1, NO_LOCK, NO_POINT, NO_STOP, R_DONE,
                     R_REPIVOT, R_SINGULAR, R_SUP_LIFTOFF, SLIP, SLIP_C_MIN, STICK, TANG_FORCE_STICK,
                     TOL_F, _free_contact, _free_slipping, _record)
from .modes import _free_consistent, _select_free_mode
from .solve import stage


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
    free_buf, tau, books = free_buf_tau
    frames_at(kt, q, ws, cw)
    rootz = fs[FS_ROOTZ]
    if mode[M_Q1] == 1:
        other = 1 if geo.pivot_is_toe else 0
        if _resting_and_pressing(kt, geo, q, qd, ws, cw, geo.sup_body, geo.pts_sup[other], rootz):
            # the other sole point comes down on the floor (it may still be approaching):
            # a plastic impact locks the pivot, so that its kinetic energy is booked
            if not _lock_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, LOCK_Q1):
                return False, R_SINGULAR
            _record(ev, evn, EV_SUP_FLAT, 1, t)
            return True, R_DONE
    # free foot: keep its contact mode only while it is consistent; otherwise pick
    # the first consistent one of the candidates (complementarity by enumeration)
    if not _free_consistent(kt, geo, q, qd, mode, fs, ws, cw, F):
        old_ct, old_ch, old_ft = mode[M_CT], mode[M_CH], mode[M_FT]
        found = _select_free_mode(kt, geo, q, qd, mode, fs, ws, cw, free_buf, tau)
        # the candidates' stages overwrote the workspace: recompute this state's stage
        stage(kt, geo, q, qd, tau, mode, fs, ws, cw, free_buf)
        frames_at(kt, q, ws, cw)
        if not found:
            _record(ev, evn, EV_INCONSISTENT, INC_NO_FREE_MODE, t)
            F = cw.forces
            if _free_slipping(mode) and F[F_FSLIPC] < SLIP_C_MIN:
                # the held mode is an ill-posed slip: the foot sticks instead, by a plastic
                # tangential impulse (an impact without collision), held for this instant
                mode[M_HOLD] = 1
                if impact(kt, geo, q, qd, mode, fs, NO_POINT, NO_LOCK, NO_STOP, TANG_FORCE_STICK, ws, cw, free_buf,
                          books) < 0:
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
            if not _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, ev, evn, t):
                return False, R_SINGULAR
            return True, R_DONE
    elif mode[M_PULL] == 1:
        mode[M_PULL] = 0
        _record(ev, evn, EV_SUP_PRESS, 0, t)
    if mode[M_Y1] == 1 and F[F_SLIPC] < SLIP_C_MIN:
        # the slipping mode is ill-posed here (the support's Painleve case, F_SLIPC): the
        # foot sticks by a plastic tangential impulse (an impact without collision)
        if not _stick_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, ev, evn, t):
            return False, R_SINGULAR
        _record(ev, evn, EV_INCONSISTENT, INC_ILL_POSED_SLIP, t)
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

