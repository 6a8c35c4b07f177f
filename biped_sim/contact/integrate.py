"""Integration of one interval of constant contact mode: the classical RK4 of the core
kernel (:func:`biped_sim.kernel.rk4_stage_state`, :func:`biped_sim.kernel.rk4_increment`)
with the contact solve as its stage, and the energy books' powers integrated with the
same stages (so that the balance closes to the integrator's order)."""

from __future__ import annotations

import numba as nb

from ..kernel import _JIT, rk4_increment, rk4_stage_state
from .layout import A_PWS, F_PCON, F_PFRIC, F_PSTOP, N_POWERS
from .solve import stage


@nb.njit(**_JIT)
def _rk4_rest(kt, geo, q0, v0, k1q, k1v, p1, tau, mode, fs, h, ws, cw, free_buf, kq, kv, qo, vo, pw):
    """RK4 of length h [s] from (q0, v0) given its first stage (slopes k1q, k1v, powers p1);
    result in (qo, vo), the energies [J] of the books B_INPUT..B_STOP in pw.  False if a
    stage is singular."""
    n = q0.shape[0]
    for i in range(n):
        kq[0, i] = k1q[i]
        kv[0, i] = k1v[i]
    pws = cw.adv[A_PWS:A_PWS + 4, :N_POWERS]
    for c in range(N_POWERS):
        pws[0, c] = p1[c]
    for s in range(1, 4):
        rk4_stage_state(q0, v0, kq, kv, s, h, qo, vo)
        if not stage(kt, geo, qo, vo, tau, mode, fs, ws, cw, free_buf):
            return False
        _stage_powers(kt, vo, tau, cw.forces, pws[s])
        for i in range(n):
            kq[s, i] = vo[i]
            kv[s, i] = cw.qdd[i]
    for i in range(n):
        qo[i] = q0[i] + rk4_increment(kq, i, h)
        vo[i] = v0[i] + rk4_increment(kv, i, h)
    for c in range(N_POWERS):
        pw[c] = rk4_increment(pws, c, h)
    return True


@nb.njit(**_JIT)
def _stage_powers(kt, v, tau, F, out):
    """The powers [W] of one stage, in the order of the books B_INPUT..B_STOP: input tau.v,
    viscous v^T D v, friction (>= 0: -F_PFRIC), constraint drift, stops."""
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
