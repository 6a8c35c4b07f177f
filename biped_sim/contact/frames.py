"""Point kinematics of the contact stages: world frames, points, their Jacobian rows,
velocities and accelerations (world axes, the tree's ground frame at the origin)."""

from __future__ import annotations

import math

import numba as nb

from ..kernel import _JIT, _joint_transforms, world_axis_of
from .layout import A_AROW, A_VROW, A_ZP, A_ZROW


@nb.njit(**_JIT)
def frames_at(kt, q, ws, cw):
    """The joint transforms (ws.R, ws.ph) and world frames (cw.WR, cw.Wp) of ``q`` (n,).

    They are a function of q alone (the tree is fixed for a workspace: a re-rooting makes new
    ones), so they are computed only when q differs, bit for bit (the sign of a zero
    included), from the coordinates they were last computed for (cw.fq): a period's start
    state needs them for the controller, the first contact solve, the force checks and the
    fall check of the step before, and computing them once gives the same numbers as every
    time.  Every stage of the contact step takes its frames from here, so nothing else may
    write those four arrays.
    """
    n = q.shape[0]
    fq = cw.fq
    if cw.fvalid[0] == 1:
        same = True
        for i in range(n):
            a = q[i]
            b = fq[i]
            if a != b or math.copysign(1.0, a) != math.copysign(1.0, b):
                same = False
                break
        if same:
            return
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, cw.WR, cw.Wp)
    for i in range(n):
        fq[i] = q[i]
    cw.fvalid[0] = 1


@nb.njit(**_JIT)
def world_frames(kt, ws, WR, Wp):
    """World rotation/origin of every body (root frame at the origin), from ws.R, ws.ph.

    Written out (the products summed in index order, as a loop over k would): the same
    numbers as the loop form at about half its time."""
    world_from_joints(kt, ws.R, ws.ph, WR, Wp)


@nb.njit(**_JIT)
def world_from_joints(kt, R, ph, WR, Wp):
    """:func:`world_frames` from the joint transforms R (n, 3, 3), ph (n, 3) given as arrays."""
    n = kt.mass.shape[0]
    parent = kt.parent      # in a local before the loop (see kernel.Record)
    for i in range(n):
        p = parent[i]
        if p < 0:
            for r in range(3):
                for c in range(3):
                    WR[i, r, c] = R[i, r, c]
                Wp[i, r] = ph[i, r]
        else:
            b00, b01, b02 = R[i, 0, 0], R[i, 0, 1], R[i, 0, 2]
            b10, b11, b12 = R[i, 1, 0], R[i, 1, 1], R[i, 1, 2]
            b20, b21, b22 = R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
            x0, x1, x2 = ph[i, 0], ph[i, 1], ph[i, 2]
            for r in range(3):
                a0, a1, a2 = WR[p, r, 0], WR[p, r, 1], WR[p, r, 2]
                WR[i, r, 0] = a0 * b00 + a1 * b10 + a2 * b20
                WR[i, r, 1] = a0 * b01 + a1 * b11 + a2 * b21
                WR[i, r, 2] = a0 * b02 + a1 * b12 + a2 * b22
                Wp[i, r] = Wp[p, r] + (a0 * x0 + a1 * x1 + a2 * x2)


@nb.njit(**_JIT)
def point_world(WR, Wp, b, off, out):
    for r in range(3):
        out[r] = Wp[b, r] + WR[b, r, 0] * off[0] + WR[b, r, 1] * off[1] + WR[b, r, 2] * off[2]


@nb.njit(inline="always", **_JIT)
def point_row(WR, Wp, b, off, r):
    """Row r (0 x, 1 y, 2 z) of :func:`point_world`, the same sum [m]."""
    return Wp[b, r] + WR[b, r, 0] * off[0] + WR[b, r, 1] * off[1] + WR[b, r, 2] * off[2]


@nb.njit(inline="always", **_JIT)
def point_jac_column(axis, parent, jtype, WR, j, P0, P1, P2, Wp):
    """Column j of the world position Jacobian of the world point P (3 components): the
    joint's world axis for a slide, the axis crossed with P - p_j for a revolute joint.
    It takes the tree's arrays (``kt.axis, kt.parent, kt.jtype``), which its callers read
    from the record once, before their loops (see kernel.Record)."""
    w0, w1, w2 = world_axis_of(axis, parent, WR, j)
    if jtype[j] == 1:
        return w0, w1, w2
    d0, d1, d2 = P0 - Wp[j, 0], P1 - Wp[j, 1], P2 - Wp[j, 2]
    return w1 * d2 - w2 * d1, w2 * d0 - w0 * d2, w0 * d1 - w1 * d0


@nb.njit(**_JIT)
def point_jac_row(kt, WR, Wp, b, off, comp, row):
    """Row ``comp`` (0 x, 1 y, 2 z) of the world position Jacobian of a point of body b."""
    n = kt.mass.shape[0]
    for j in range(n):
        row[j] = 0.0
    P0 = point_row(WR, Wp, b, off, 0)
    P1 = point_row(WR, Wp, b, off, 1)
    P2 = point_row(WR, Wp, b, off, 2)
    axis, parent, jtype = kt.axis, kt.parent, kt.jtype
    j = b
    while j >= 0:
        row[j] = point_jac_column(axis, parent, jtype, WR, j, P0, P1, P2, Wp)[comp]
        j = parent[j]


@nb.njit(**_JIT)
def point_bias_acc(kt, ws, WR, b, off, comp):
    """Component ``comp`` of J_dot q_dot for a point of body b (world axes), using the
    q_ddot = 0 accelerations of the last :func:`biped_sim.rnea.bias_world` call (world axes;
    they include +g on the root, taken off here)."""
    w0, w1, w2 = ws.w[b, 0], ws.w[b, 1], ws.w[b, 2]
    d0, d1, d2 = ws.wd[b, 0], ws.wd[b, 1], ws.wd[b, 2]
    Rb = WR[b]
    r0 = Rb[0, 0] * off[0] + Rb[0, 1] * off[1] + Rb[0, 2] * off[2]
    r1 = Rb[1, 0] * off[0] + Rb[1, 1] * off[1] + Rb[1, 2] * off[2]
    r2 = Rb[2, 0] * off[0] + Rb[2, 1] * off[1] + Rb[2, 2] * off[2]
    c0 = w1 * r2 - w2 * r1
    c1 = w2 * r0 - w0 * r2
    c2 = w0 * r1 - w1 * r0
    if comp == 0:
        return ws.a[b, 0] + (d1 * r2 - d2 * r1) + (w1 * c2 - w2 * c1)
    if comp == 1:
        return ws.a[b, 1] + (d2 * r0 - d0 * r2) + (w2 * c0 - w0 * c2)
    return ws.a[b, 2] + (d0 * r1 - d1 * r0) + (w0 * c1 - w1 * c0) - kt.gravity


@nb.njit(**_JIT)
def _point_vel(kt, cw, b, off, comp, qd):
    """Component ``comp`` of a body point's world velocity [m/s]; frames in cw."""
    n = qd.shape[0]
    row = cw.adv[A_VROW, :n]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, comp, row)
    v = 0.0
    for j in range(n):
        v += row[j] * qd[j]
    return v


@nb.njit(**_JIT)
def _point_zv(kt, cw, b, off, qd, rootz, out):
    """(world z [m], z velocity [m/s], y velocity [m/s]) of a body point; frames in cw."""
    n = qd.shape[0]
    P = cw.adv[A_ZP, :3]
    point_world(cw.WR, cw.Wp, b, off, P)
    row = cw.adv[A_ZROW, :n]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, 2, row)
    vz = 0.0
    for j in range(n):
        vz += row[j] * qd[j]
    point_jac_row(kt, cw.WR, cw.Wp, b, off, 1, row)
    vy = 0.0
    for j in range(n):
        vy += row[j] * qd[j]
    out[0] = P[2] + rootz
    out[1] = vz
    out[2] = vy


@nb.njit(**_JIT)
def _point_acc(kt, geo, ws, cw, body, off, comp, qdd):
    """Component ``comp`` of a body point's world acceleration [m/s^2] for ``qdd``; frames
    in cw, the q_ddot = 0 accelerations of the last bias_world call in ws (world axes)."""
    n = qdd.shape[0]
    row = cw.adv[A_AROW, :n]
    point_jac_row(kt, cw.WR, cw.Wp, body, off, comp, row)
    a = point_bias_acc(kt, ws, cw.WR, body, off, comp)
    for j in range(n):
        a += row[j] * qdd[j]
    return a
