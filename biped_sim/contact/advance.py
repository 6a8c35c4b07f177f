"""The hybrid step: :func:`advance` integrates up to dt under constant torques, stage by stage
(see the package docstring for the pipeline), stopping early where the plant must act."""

from __future__ import annotations

import math

import numba as nb

from ..kernel import _JIT
from .checks import _force_checks, _note_releases, _pull_books
from .events import (_cache_hit, _cache_store, _event_slope, _event_values, _fall_check, _hermite_root,
                     _touchdown_root)
from .frames import frames_at
from .impact import _hold, _lock_support, _stick_support, impact
from .integrate import _integrate_rest, _stage_powers
from .layout import (A_BASE, A_D0, A_D1, A_G0, A_G1, A_G1END, A_GDP, A_GP, A_K1Q, A_K1V, A_P1,
                     A_PW, A_Q0, A_Q1, A_V0, A_V1, EV_FREE_STICK, EV_INCONSISTENT, EV_STOP_HIT, EV_SUP_FLAT,
                     EV_SUP_STICK, EV_TOUCHDOWN, F_LEN, FS_ROOTZ, G_FREE, G_FREE_SLIP, G_STOP, G_SUP_POINT,
                     G_SUP_SLIP, INC_CYCLE, INC_SLIP_BLEW_UP, INC_ZENO, LOCK_Q1, LOCK_Y1, M_AIRBORNE, M_AP, M_CH,
                     M_CT, M_HOLD, M_JUSTLEFT, M_Q1, M_SLIPBLOCK, M_Y1, N_EVCAND, N_POWERS, NO_LOCK, NO_POINT,
                     NO_STOP, R_DONE, R_EVENTS, R_EXCHANGE, R_NONFINITE, R_SINGULAR, STICK, TANG_FORCE_STICK,
                     MAX_HALVINGS, MAX_SHORT_PASSES, ST_HALVINGS, ST_MAX_ERR, ST_OVER, ST_SHORT, TANG_MODE,
                     TANG_TRY_STICK, TOL_G, V_WILD, ZENO_EVENTS, _free_contact, _free_slipping, _record)
from .modes import _new_instant, _visit
from .solve import stage


@nb.njit(**_JIT)
def advance(kt, geo, hs, tau, dt, sc):
    """Advance the hybrid state ``hs`` (:class:`~.state.HybridState`) by up to ``dt`` [s]
    under constant ``tau`` (n,) [N, N m], in place, with the scratch ``sc``
    (:class:`~.state.Scratch`).

    Returns (code, time used [s]).  R_DONE: the whole dt was integrated.  Other codes
    stop early at the time used, for the caller (:class:`biped_sim.plant.Plant`) to act:
    R_EXCHANGE (the free foot just stuck: a support exchange is possible), R_REPIVOT
    (the flat support foot wants to rock on its other sole point), R_SUP_LIFTOFF (the
    support's normal force would pull), falls, a non-finite state (the last finite
    state is kept) or a singular system.  Events inside the step are located to
    TOL_G and recorded in ``sc.ev`` (kind, arg, time from the call start); ``sc.forces_out``
    holds the contact forces at the start of the last interval.

    Step-size control (``geo.sub_tol`` > 0, ``simulation.substep_tolerance``): the
    sampling period stays the paper's, but an interval whose error estimate exceeds
    ``sub_tol`` is halved (at most MAX_HALVINGS times) and the step goes on from its end
    in further intervals.  The estimate is the difference between the scheme's end
    velocities and the explicit Euler step's from the same first stage (for Heun exactly
    h/2 |a(end) - a(start)|, its local error) [rad/s, m/s]; the semi-implicit Euler scheme
    has none and is never subdivided.  ``cw.stats`` counts halvings and the estimates seen.
    """
    q, qd, mode, fs, books = hs.q, hs.qd, hs.mode, hs.fs, hs.books
    ws, cw, free_buf, ev, evn, forces_out = sc.ws, sc.cw, sc.free_buf, sc.ev, sc.evn, sc.forces_out
    n = q.shape[0]
    t = 0.0
    A = cw.adv
    q0, v0, k1q, k1v = A[A_Q0, :n], A[A_V0, :n], A[A_K1Q, :n], A[A_K1V, :n]
    p1 = A[A_P1, :N_POWERS]
    q1, v1 = A[A_Q1, :n], A[A_V1, :n]
    pw = A[A_PW, :N_POWERS]
    g0, d0, g1, d1 = A[A_G0, :N_EVCAND], A[A_D0, :N_EVCAND], A[A_G1, :N_EVCAND], A[A_D1, :N_EVCAND]
    gp, gdp = A[A_GP, :N_EVCAND], A[A_GDP, :N_EVCAND]
    # the floor level of each free sole point's event in this interval: 0, or its start
    # height when it starts below (a Baumgarte-corrected drift of a released point), so
    # that a point released on the floor must move down from where it is to touch down
    base = A[A_BASE, :N_EVCAND]
    ispos = cw.advi
    _new_instant(cw, mode)
    zeno = False
    stats = cw.stats
    n_short = 0         # passes that ended early by the step-size control (not events)
    for _event in range(16 + MAX_SHORT_PASSES):
        remaining = dt - t
        if remaining <= 1e-15:
            break
        if _event - n_short >= 16:
            break
        if _event - n_short >= ZENO_EVENTS and not zeno:
            # events accumulating inside one step (a rocking or slip-stick sequence whose
            # events come ever closer, e.g. 19 ns apart): hold the contact mode for the rest
            # of the step, taking the limit where both free sole points are down
            zeno = True
            _record(ev, evn, EV_INCONSISTENT, INC_ZENO, t)
            if not _hold(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books):
                return R_SINGULAR, t
        if mode[M_HOLD] == 0 and _visit(cw, mode):
            # an event at this same instant led back to a mode already visited here
            _record(ev, evn, EV_INCONSISTENT, INC_CYCLE, t)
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
                _record(ev, evn, EV_INCONSISTENT, INC_CYCLE, t)
        # in locals before the loops (see kernel.Record)
        forces, qdd = cw.forces, cw.qdd
        for i in range(F_LEN):
            forces_out[i] = forces[i]
        for i in range(n):
            q0[i] = q[i]
            v0[i] = qd[i]
            k1q[i] = qd[i]
            k1v[i] = qdd[i]
        _stage_powers(kt, qd, tau, forces, p1)
        # the event functions at the start state: the end of the last step's when nothing
        # changed since (same q, q_dot and mode, compared exactly), else computed
        if _cache_hit(cw, q0, v0, mode):
            gcache, dcache = cw.gcache, cw.dcache
            for c in range(N_EVCAND):
                g0[c] = gcache[c]
                d0[c] = dcache[c]
        else:
            _event_values(kt, geo, q0, v0, mode, fs, ws, cw, g0, d0, ispos, False)
        for c in range(N_EVCAND):
            base[c] = 0.0
        for c in range(G_FREE, G_FREE + 2):
            if g0[c] < 0.0 and math.isfinite(g0[c]):
                base[c] = g0[c]
                g0[c] = 0.0
        h = remaining
        if not _integrate_rest(kt, geo, tau, mode, fs, h, ws, cw, free_buf):
            return R_SINGULAR, t
        shortened = False
        for _half in range(MAX_HALVINGS + 1):
            err = 0.0
            for i in range(n):
                e = abs(v1[i] - v0[i] - h * k1v[i])
                if not math.isfinite(e):
                    err = math.inf
                    break
                if e > err:
                    err = e
            if _half == 0:      # the distribution of the full intervals' estimates
                if err > stats[ST_MAX_ERR]:
                    stats[ST_MAX_ERR] = err
                lim = 1e-3
                for b in range(4):
                    if err > lim:
                        stats[ST_OVER + b] += 1
                    lim *= 10.0
            if not (geo.sub_tol > 0.0 and err > geo.sub_tol) or _half == MAX_HALVINGS \
                    or n_short >= MAX_SHORT_PASSES:
                break
            h *= 0.5
            shortened = True
            stats[ST_HALVINGS] += 1
            if not _integrate_rest(kt, geo, tau, mode, fs, h, ws, cw, free_buf):
                return R_SINGULAR, t
        finite = True       # every coordinate and rate finite
        tame = True         # and every rate below V_WILD
        for i in range(n):
            if not (math.isfinite(q1[i]) and math.isfinite(v1[i])):
                finite = False
            elif abs(v1[i]) >= V_WILD:
                tame = False
        if not (finite and tame):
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
                _record(ev, evn, EV_INCONSISTENT, INC_SLIP_BLEW_UP, t)
                continue
            if mode[M_Y1] == 1 or not finite:
                return R_NONFINITE, t
            # finite but wild without a slipping support: integrated on (no ill-posed slip to stop)
        _event_values(kt, geo, q1, v1, mode, fs, ws, cw, g1, d1, ispos, False)
        g1_end = A[A_G1END, :N_EVCAND]      # the end values as computed (for the cache)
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
                if c < G_FREE + 2 and g1[c] > -TOL_G and g0[c] <= 0.0:
                    continue            # a point resting on the floor after lift-off
                if c < G_FREE + 2 or c == G_SUP_POINT:
                    # the heights' slopes, left out of the event values until needed
                    _event_slope(kt, geo, q0, v0, fs, ws, cw, c, d0)
                    _event_slope(kt, geo, q1, v1, fs, ws, cw, c, d1)
                if c < G_FREE + 2:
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
            for c in range(N_POWERS):
                books[c] += pw[c]
            _pull_books(books, forces_out, h)
            t += h
            if shortened:
                n_short += 1
                stats[ST_SHORT] += 1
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
                for c in range(N_POWERS):
                    pw[c] = 0.0
                break
            if not _integrate_rest(kt, geo, tau, mode, fs, he, ws, cw, free_buf):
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
        for c in range(N_POWERS):
            books[c] += pw[c]
        _pull_books(books, forces_out, max(he, 0.0))
        t += max(he, 0.0)
        if he > 0.0:
            _new_instant(cw, mode)
            if zeno:
                mode[M_HOLD] = 1
        # apply the transition
        ct0, ch0 = mode[M_CT], mode[M_CH]
        if best < G_FREE + 2:
            pt = best - G_FREE
            stick_try = TANG_MODE if _free_slipping(mode) else TANG_TRY_STICK
            res = impact(kt, geo, q, qd, mode, fs, pt, NO_LOCK, NO_STOP, stick_try, ws, cw, free_buf, books)
            if res < 0:
                return R_SINGULAR, t
            mode[M_JUSTLEFT] = 0
            _record(ev, evn, EV_TOUCHDOWN, pt, t)
            if res == STICK and _free_contact(mode) and (mode[M_AIRBORNE] == 1 or not geo.need_airborne):
                return R_EXCHANGE, t
        elif best == G_SUP_POINT:
            if not _lock_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, LOCK_Q1):
                return R_SINGULAR, t
            _record(ev, evn, EV_SUP_FLAT, 0, t)
        elif best == G_SUP_SLIP:
            if not _lock_support(kt, geo, q, qd, mode, fs, ws, cw, free_buf, books, LOCK_Y1):
                return R_SINGULAR, t
            _record(ev, evn, EV_SUP_STICK, 0, t)
        elif best == G_FREE_SLIP:
            res = impact(kt, geo, q, qd, mode, fs, NO_POINT, NO_LOCK, NO_STOP, TANG_FORCE_STICK, ws, cw, free_buf,
                         books)
            if res < 0:
                return R_SINGULAR, t
            if res == STICK and _free_contact(mode):
                _record(ev, evn, EV_FREE_STICK, mode[M_AP], t)
                if mode[M_AIRBORNE] == 1 or not geo.need_airborne:
                    return R_EXCHANGE, t
        else:
            k = best - G_STOP
            if impact(kt, geo, q, qd, mode, fs, NO_POINT, NO_LOCK, k, TANG_MODE, ws, cw, free_buf, books) < 0:
                return R_SINGULAR, t
            _record(ev, evn, EV_STOP_HIT, k, t)
        _note_releases(ct0, ch0, mode, ev, evn, t)
    if dt - t > 1e-15:
        return R_EVENTS, t
    frames_at(kt, q, ws, cw)
    return _fall_check(kt, geo, cw, fs[FS_ROOTZ]), t
