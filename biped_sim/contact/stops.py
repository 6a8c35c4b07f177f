"""Joint range stops, one model chosen per run (``Geo.stop_k``, from the open choice
``stop_model``): a rigid stop (``stop_k == 0``) is a unilateral constraint row while it is
active, hit by a plastic impact located as an event; a spring stop (``stop_k > 0``) is a
one-sided spring-damper that only pushes out of the range, with no row and no event.

Each model contributes to the step through the functions here, and only here is the
choice read: the constraint rows (:func:`stop_rows`, rigid), the generalised forces
(:func:`stop_forces`, spring) and the event functions (:func:`stop_event_values`, rigid).
"""

from __future__ import annotations

import numba as nb

from ..kernel import _JIT
from .layout import F_STOP, G_STOP, M_STOP, ROW_STOP


@nb.njit(**_JIT)
def springs(geo):
    """The stops are spring-dampers (else rigid constraints)."""
    return geo.stop_k > 0.0


@nb.njit(**_JIT)
def stop_rows(geo, q, mode, new_stop, cw, m):
    """Append the rows of the active rigid stops (and of ``new_stop``, being hit) to the
    constraint rows from row m; returns the new row count.  A spring stop is never active."""
    n = q.shape[0]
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
            cw.rows_kind[m] = ROW_STOP + k
            cw.rows_pt[m] = -1
            m += 1
    return m


@nb.njit(**_JIT)
def stop_forces(geo, q, qd, rhs, F):
    """Add the spring stops' torques [N m] to ``rhs`` (the generalised forces) and to
    F[F_STOP + k]; returns their power [W].  Rigid stops: nothing (their force is a row's)."""
    p_spring = 0.0
    if springs(geo):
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
    return p_spring


@nb.njit(**_JIT)
def stop_event_values(geo, q, qd, mode, g, gd):
    """The event functions of the inactive rigid stops (>= 0 inside the range, crossing zero
    at the hit) and their derivatives, in g/gd[G_STOP + k].  Spring stops have no events."""
    if springs(geo):
        return
    for k in range(geo.n_stops):
        if mode[M_STOP + k] == 0:
            j0 = geo.stop_idx[k]
            g[G_STOP + k] = geo.stop_sign[k] * (q[j0] - geo.stop_lim[k])
            gd[G_STOP + k] = geo.stop_sign[k] * qd[j0]
