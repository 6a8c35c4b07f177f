"""Integration of one interval of constant contact mode (``simulation.integrator``): the
classical RK4 of the core kernel (:func:`biped_sim.kernel.rk4_stage_state`,
:func:`biped_sim.kernel.rk4_increment`), Heun's explicit trapezoid or semi-implicit
(symplectic) Euler, with the contact solve as the stage and the energy books' powers
integrated as the scheme's own discrete work (so that the balance closes to the scheme's
order; test/test_integrators.py measures both orders)."""

from __future__ import annotations

import numba as nb

from ..kernel import _JIT, rk4_increment, rk4_stage_state
from .layout import A_K1Q, A_K1V, A_KQ, A_KV, A_P1, A_PW, A_PWS, A_Q0, A_Q1, A_V0, A_V1, F_PCON, F_PFRIC, F_PSTOP, N_POWERS
from .solve import stage


#: simulation.integrator codes (Geo.integrator)
INT_RK4, INT_EULER, INT_HEUN = 0, 1, 2
INTEGRATORS = {"rk4": INT_RK4, "semi_implicit_euler": INT_EULER, "heun": INT_HEUN}


@nb.njit(**_JIT)
def _integrate_rest(kt, geo, tau, mode, fs, h, ws, cw, free_buf):
    """One step of length h [s] from (q0, v0) given its first stage (slopes k1q, k1v, powers
    p1 at the start state); the result in (q1, v1), the energies [J] of the books
    B_INPUT..B_STOP in pw.  All of these are the step's scratch rows ``cw.adv[A_*]``
    (:mod:`.layout`), taken here rather than passed: an array argument passes as seven
    words and a reference-count call, and :func:`~.advance.advance` calls this three times.
    False if a stage is singular.  The scheme is ``geo.integrator``:

    * RK4 (4 stages): the books are the same quadrature of the stage powers.
    * Heun (2 stages, explicit trapezoid): the trapezoid of the two stage powers.
    * Semi-implicit Euler (1 stage): v1 = v0 + h a(q0, v0), q1 = q0 + h v1.  The input and
      viscous work on the step's velocities (tau.(v0 + v1)/2, v0^T D v1: the velocities whose
      product with the impulse h M a is the kinetic-energy change to O(h^2) per step), the
      contact and stop powers of the start forces.
    """
    if geo.integrator == INT_EULER:
        return _euler(kt, tau, h, cw)
    if geo.integrator == INT_HEUN:
        return _heun(kt, geo, tau, mode, fs, h, ws, cw, free_buf)
    return _rk4(kt, geo, tau, mode, fs, h, ws, cw, free_buf)


@nb.njit(**_JIT)
def _euler(kt, tau, h, cw):
    n = tau.shape[0]
    A = cw.adv
    q0, v0, k1v, p1 = A[A_Q0, :n], A[A_V0, :n], A[A_K1V, :n], A[A_P1, :N_POWERS]
    qo, vo, pw = A[A_Q1, :n], A[A_V1, :n], A[A_PW, :N_POWERS]
    damping = kt.damping
    pin = 0.0
    pv = 0.0
    for i in range(n):
        vo[i] = v0[i] + h * k1v[i]
        qo[i] = q0[i] + h * vo[i]
        pin += tau[i] * 0.5 * (v0[i] + vo[i])
        pv += damping[i] * v0[i] * vo[i]
    pw[0] = h * pin
    pw[1] = h * pv
    for c in range(2, N_POWERS):
        pw[c] = h * p1[c]
    return True


@nb.njit(**_JIT)
def _heun(kt, geo, tau, mode, fs, h, ws, cw, free_buf):
    n = tau.shape[0]
    A = cw.adv
    q0, v0, k1q, k1v, p1 = A[A_Q0, :n], A[A_V0, :n], A[A_K1Q, :n], A[A_K1V, :n], A[A_P1, :N_POWERS]
    qo, vo, pw = A[A_Q1, :n], A[A_V1, :n], A[A_PW, :N_POWERS]
    for i in range(n):
        qo[i] = q0[i] + h * k1q[i]
        vo[i] = v0[i] + h * k1v[i]
    if not stage(kt, geo, qo, vo, tau, mode, fs, ws, cw, free_buf):
        return False
    p2 = A[A_PWS, :N_POWERS]
    _stage_powers(kt, vo, tau, cw.forces, p2)
    h2 = 0.5 * h
    qdd = cw.qdd        # in a local before the loop (see kernel.Record)
    for i in range(n):
        qo[i] = q0[i] + h2 * (k1q[i] + vo[i])
        vo[i] = v0[i] + h2 * (k1v[i] + qdd[i])
    for c in range(N_POWERS):
        pw[c] = h2 * (p1[c] + p2[c])
    return True


@nb.njit(**_JIT)
def _rk4(kt, geo, tau, mode, fs, h, ws, cw, free_buf):
    n = tau.shape[0]
    A = cw.adv
    q0, v0, k1q, k1v, p1 = A[A_Q0, :n], A[A_V0, :n], A[A_K1Q, :n], A[A_K1V, :n], A[A_P1, :N_POWERS]
    kq, kv = A[A_KQ:A_KQ + 4, :n], A[A_KV:A_KV + 4, :n]
    qo, vo, pw = A[A_Q1, :n], A[A_V1, :n], A[A_PW, :N_POWERS]
    for i in range(n):
        kq[0, i] = k1q[i]
        kv[0, i] = k1v[i]
    pws = A[A_PWS:A_PWS + 4, :N_POWERS]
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
