"""h(q, q_dot) + g(q) by the Newton-Euler recursion (Eqs. 1-14) in world axes.

The kernel's :func:`biped_sim.kernel._bias` runs the recursion of Eqs. 1-14 in each body's
own frame, as the paper writes it: every velocity and acceleration is rotated into the child
(three rotations a body on the way out) and every force and moment back into the parent (two
on the way in).  The contact step already has each body's world rotation and origin
(:func:`biped_sim.contact.frames.frames_at`) and, from its mass matrix
(:func:`biped_sim.crba.mass_matrix_world`), each joint's world axis and each body's inertia
and centre of mass in world axes; with those the same recursion needs no rotation at all:

* out (q_ddot = 0; the ground accelerates upward at g, which puts gravity in every link):
  the origin of body i moves with its parent, a_i = a_p + wd_p x d_i + w_p x (w_p x d_i)
  (d_i = p_i - p_p; Eqs. 3, 7), plus 2 w_p x z_i q_dot_i for a slide (Eq. 7); a revolute
  joint adds w_i = w_p + z_i q_dot_i and wd_i = wd_p + w_p x z_i q_dot_i (Eqs. 1-2), a slide
  neither (Eqs. 5-6);
* each link: the centre-of-mass acceleration a_c = a_i + wd_i x r_i + w_i x (w_i x r_i)
  (Eqs. 4, 8), F = m a_c, N = I wd_i + w_i x I w_i about the centre of mass (Eqs. 9-10);
* in (children before parents): f_i = F + the children's f, n_i = N + r_i x F + the children's
  n_c + d_c x f_c, about the body's origin (Eqs. 11-12); the joint's generalised force
  z_i . n_i (Eq. 13) or z_i . f_i for the slide (Eq. 14).

Same vector as the kernel's to rounding (``test/test_crba_ltl.py``).  It leaves in the
workspace what the contact rows' J_dot q_dot need (:func:`biped_sim.contact.frames.point_bias_acc`)
-- ws.w, ws.wd, ws.a: each body's angular velocity, angular acceleration and origin
acceleration for q_ddot = 0, in world axes (the kernel's are in body axes) -- and in ws.f[0]
the force the root's children exert through it (the support's normal force row, as the
kernel's; the root slides without turning, so its axes are the world's).
"""

from __future__ import annotations

import numba as nb

from .kernel import _JIT, carried_acc, joint_motion, link_wrench, parent_motion


@nb.njit(**_JIT)
def bias_world(kt, q, qd, WR, Wp, ws):
    """h(q, q_dot) + g(q) (n,) into ws.b [N, N m], for the world frames WR, Wp of q and the
    axes, inertias and centres of mass :func:`~biped_sim.crba.mass_matrix_world` left in ws
    for the same q (call that first).  No joint friction.  Also fills ws.w, ws.wd, ws.a
    (n, 3) world axes and ws.f, ws.nn (n, 3): the forces and moments (about each origin) the
    children transmit."""
    n = q.shape[0]
    S, Iw, rc = ws.Sw, ws.Iw, ws.rc
    w, wd, a, f, nn, b = ws.w, ws.wd, ws.a, ws.f, ws.nn, ws.b
    g = kt.gravity
    # in locals before the loops (see kernel.Record)
    parent, jtype, mass = kt.parent, kt.jtype, kt.mass
    for i in range(n):
        p = parent[i]
        wp0, wp1, wp2, dp0, dp1, dp2, ap0, ap1, ap2 = parent_motion(w, wd, a, p, g)
        if p < 0:
            t0, t1, t2 = ap0, ap1, ap2       # the ground does not turn: nothing is carried
        else:
            t0, t1, t2 = carried_acc(ap0, ap1, ap2, dp0, dp1, dp2, wp0, wp1, wp2,
                                     Wp[i, 0] - Wp[p, 0], Wp[i, 1] - Wp[p, 1], Wp[i, 2] - Wp[p, 2])
        slide = jtype[i] == 1         # the axis: the linear part of S for a slide, else the angular
        o = 3 if slide else 0
        (w[i, 0], w[i, 1], w[i, 2], wd[i, 0], wd[i, 1], wd[i, 2], a[i, 0], a[i, 1], a[i, 2]) = joint_motion(
            slide, S[i, o], S[i, o + 1], S[i, o + 2], qd[i], wp0, wp1, wp2, dp0, dp1, dp2, t0, t1, t2)
    for i in range(n):
        for r in range(3):
            f[i, r] = 0.0
            nn[i, r] = 0.0
    for i in range(n - 1, -1, -1):
        # the kernel's link equations, here with world-axes inertia and centre of mass
        f0, f1, f2, n0, n1, n2 = link_wrench(mass[i], Iw[i], rc[i], w[i], wd[i], a[i], f[i], nn[i])
        if jtype[i] == 1:
            b[i] = S[i, 3] * f0 + S[i, 4] * f1 + S[i, 5] * f2          # Eq. 14
        else:
            b[i] = S[i, 0] * n0 + S[i, 1] * n1 + S[i, 2] * n2          # Eq. 13
        p = parent[i]
        if p >= 0:
            x0, x1, x2 = Wp[i, 0] - Wp[p, 0], Wp[i, 1] - Wp[p, 1], Wp[i, 2] - Wp[p, 2]
            f[p, 0] += f0
            f[p, 1] += f1
            f[p, 2] += f2
            nn[p, 0] += n0 + (x1 * f2 - x2 * f1)
            nn[p, 1] += n1 + (x2 * f0 - x0 * f2)
            nn[p, 2] += n2 + (x0 * f1 - x1 * f0)
