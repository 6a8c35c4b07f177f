"""The combined controller (Eqs. 16-24) compiled with numba, for the closed loop.

Same equations as the readable :mod:`biped_control.visual_lifting` and
:mod:`biped_control.feedforward` (tests compare the two to 1e-12); the parameters are
packed into arrays by :func:`pack_params` so the compiled loop takes few arguments.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from biped_sim.contact import point_row, point_world, world_frames
from biped_sim.contact.frames import point_jac_column
from biped_sim.kernel import _JIT, _joint_transforms
from biped_sim.tree import HEAD_CHAIN, KinematicTree

from .params import ControlParams

# float parameters
(P_KPX, P_KPY, P_KPZ, P_PSIX, P_PSIY, P_PSIZ, P_D, P_AT2, P_AT3, P_AT51, P_AT52, P_AT6, P_AT71, P_AT72,
 P_AT73, P_AW8, P_WT2, P_WT3, P_WT51, P_WT52, P_WT6, P_WW8, P_T5SW, P_Q7F, P_Q7C, P_OFF, P_SLIDE) = range(27)
P_LEN = 27
# int parameters
I_ST2, I_ST3, I_ST5, I_ST6, I_ST7, I_SW8, I_REF, I_AXES = range(8)
I_LEN = 8
REF_KINDS = ("toe", "ankle", "heel", "contact_point")


def pack_params(params: ControlParams) -> tuple[np.ndarray, np.ndarray]:
    f = params.ff
    p = np.zeros(P_LEN)
    p[[P_KPX, P_KPY, P_KPZ]] = params.kp
    p[[P_PSIX, P_PSIY, P_PSIZ]] = params.psi_desired
    p[P_D] = params.d
    for i, k in zip(range(P_AT2, P_AW8 + 1), ("A_t2", "A_t3", "A_t51", "A_t52", "A_t6", "A_t71", "A_t72",
                                             "A_t73", "A_w8")):
        p[i] = f[k]
    for i, k in zip(range(P_WT2, P_WW8 + 1), ("w_t2", "w_t3", "w_t51", "w_t52", "w_t6", "w_w8")):
        p[i] = f[k]
    p[P_T5SW], p[P_Q7F], p[P_Q7C] = f["t5_switch_time_s"], f["q7_float_limit"], f["q7_contact_limit"]
    p[P_OFF], p[P_SLIDE] = params.psi_offset, params.slide_time
    iv = np.zeros(I_LEN, dtype=np.int64)
    iv[:6] = (params.sign_t2, params.sign_t3, params.sign_t5, params.sign_t6, params.sign_t7, params.sign_w8)
    iv[I_REF] = REF_KINDS.index(params.psi_reference)
    iv[I_AXES] = 1 if params.psi_axes == "head_fixed" else 0
    return p, iv


def tree_points(tree: KinematicTree, params: ControlParams) -> tuple[int, np.ndarray, np.ndarray]:
    """(head body, head point offset, support-foot reference offset in body 1's frame)."""
    hb, hoff = tree.point(params.psi_point)
    side = tree.root.side
    kind = params.psi_reference
    ref_off = np.zeros(3) if kind == "contact_point" else np.array(tree.point(f"{side}_{kind}")[1], dtype=float)
    return hb, np.array(hoff, dtype=float), ref_off


HEAD_CHAIN_ARR = np.array(HEAD_CHAIN, dtype=np.int64)
#: the controller's scratch row (``row``) holds n + ROW_EXTRA entries: a Jacobian row, then
#: the reference, the force and psi (3 each)
ROW_EXTRA = 9


@nb.njit(**_JIT)
def support_reference_k(q, W_p_root, ref_kind, ref_off, offset, WR, Wp, out):
    """World position of psi's reference on the support foot (body 1), + forward offset."""
    if ref_kind == 3:
        out[0] = W_p_root[0]
        out[1] = W_p_root[1] + q[0]
        out[2] = W_p_root[2]
    else:
        point_world(WR, Wp, 1, ref_off, out)
        for r in range(3):
            out[r] += W_p_root[r]
        out[2] = W_p_root[2]      # the floor under the point (see visual_lifting.support_reference)
    out[1] += offset


@nb.njit(**_JIT)
def reference_k(q, W_p_root, t, t2, W_start, p, iv, ref_off, WR, Wp, out):
    """The sliding reference W_p_ref(t) (3,)."""
    support_reference_k(q, W_p_root, iv[I_REF], ref_off, p[P_OFF], WR, Wp, out)
    T = p[P_SLIDE]
    a = 1.0
    if T > 0.0:
        a = min(max((t - t2) / T, 0.0), 1.0)
    for r in range(3):
        out[r] = W_start[r] + a * (out[r] - W_start[r])


@nb.njit(**_JIT)
def combined_torque_k(kt, q, W_p_root, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                      head_off, ref_off, ws, WR, Wp, row, tau):
    """tau (n,) of Eq. 24 into ``tau``; the true head pose from the state (ideal vision)."""
    head = np.empty(3)
    kinematic_head_k(kt, q, W_p_root, head_body, head_off, ws, WR, Wp, head)
    torque_at_head_k(kt, q, W_p_root, head, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                     head_off, ref_off, WR, Wp, row, tau)


@nb.njit(**_JIT)
def combined_torque_frames_k(kt, q, W_p_root, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                             head_off, ref_off, WR, Wp, row, tau, head):
    """:func:`combined_torque_k` with the world frames of ``q`` (root at the origin) given in
    WR, Wp, as the plant's step leaves them (``biped_sim.contact.frames_at``): the
    closed loop computes the kinematics of a state once for the plant and the controller.
    ``head`` (3,): scratch, left holding the true head point [m, world]."""
    head_point_k(WR, Wp, head_body, head_off, W_p_root, head)
    torque_at_head_k(kt, q, W_p_root, head, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                     head_off, ref_off, WR, Wp, row, tau)


@nb.njit(**_JIT)
def kinematic_head_k(kt, q, W_p_root, head_body, head_off, ws, WR, Wp, out):
    """World head point (3,) [m] of the state (q, W_p_root) into ``out``; leaves the world
    frames of ``q`` (root at the origin) in WR, Wp."""
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, WR, Wp)
    head_point_k(WR, Wp, head_body, head_off, W_p_root, out)


@nb.njit(**_JIT)
def head_point_k(WR, Wp, head_body, head_off, W_p_root, out):
    """World head point (3,) [m] into ``out`` from the world frames WR, Wp of the state
    (root at the origin) and the root's world position ``W_p_root``."""
    point_world(WR, Wp, head_body, head_off, out)
    for r in range(3):
        out[r] += W_p_root[r]


@nb.njit(**_JIT)
def combined_torque_est_k(kt, qc, W_est, vmode, vc, t, t2, W_start, support_right, free_floating, p, iv,
                          head_body, head_off, ref_off, ws, WR, Wp, row, tau, head_kin):
    """Eq. 24 with the head point from the vision estimate (camera mode).

    ``qc`` (n,): the controller's coordinates -- the joint angles and the support pivot
    angle q1 of the state, the unmeasured slip y1 = qc[0] set to 0; ``W_est`` (3,) [m]: the
    dead-reckoned world position of the support point (see
    :class:`biped_control.head_feedback.HeadFeedback`).  ``vmode`` 1 (hold): the head point
    is ``vc`` (the last estimate, world [m]); 2 (predict): the kinematic head point
    ``W_est + FK(qc)`` plus the correction ``vc``.  psi's reference is formed from
    ``W_est`` and ``qc`` like the ideal controller's from the true state.  ``head_kin`` (3,)
    receives the kinematic head point ``W_est + FK(qc)`` [m] (what predict records).
    """
    kinematic_head_k(kt, qc, W_est, head_body, head_off, ws, WR, Wp, head_kin)
    head = np.empty(3)
    if vmode == 1:
        for r in range(3):
            head[r] = vc[r]
    else:
        for r in range(3):
            head[r] = head_kin[r] + vc[r]
    torque_at_head_k(kt, qc, W_est, head, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                     head_off, ref_off, WR, Wp, row, tau)


def root_change_shift(*, tree, kt, q, old_root, ws, WR, Wp) -> np.ndarray:
    """World vector (3,) [m] from the sole point of ``old_root`` (side, pivot) to that of
    the tree's own root, both in the tree ``tree`` (packed: ``kt``) at coordinates ``q``:
    how far the support point moved at a change of support (joint angles only).  WR, Wp:
    scratch world frames."""
    b_new, off_new = tree.point(f"{tree.root.side}_{tree.root.pivot}")
    b_old, off_old = tree.point(f"{old_root.side}_{old_root.pivot}")
    shift = np.zeros(3)
    support_shift_k(kt, q, np.int64(b_new), np.array(off_new, dtype=float), np.int64(b_old),
                    np.array(off_old, dtype=float), ws, WR, Wp, shift)
    return shift


@nb.njit(**_JIT)
def support_shift_k(kt, q, b_new, off_new, b_old, off_old, ws, WR, Wp, out):
    """World vector (3,) [m] from the old support point to the new one, both sole points of
    the tree of ``q`` (joint angles only: the root position and slip cancel)."""
    _joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, WR, Wp)
    a = np.empty(3)
    b = np.empty(3)
    point_world(WR, Wp, b_new, off_new, a)
    point_world(WR, Wp, b_old, off_old, b)
    for r in range(3):
        out[r] = a[r] - b[r]


@nb.njit(**_JIT)
def head_chain_torque(kt, WR, Wp, b, off, force, tau):
    """tau[j] += J_h[:, j] . force [N m] for the joints j of the head chain (HEAD_CHAIN), J_h the
    world position Jacobian of the point ``off`` of body b (Eq. 17's J_h^T f): its three rows
    in one walk down the point's chain (the columns point_jac_row's rows are made of), added
    in the same order (x, y, z)."""
    P0 = point_row(WR, Wp, b, off, 0)
    P1 = point_row(WR, Wp, b, off, 1)
    P2 = point_row(WR, Wp, b, off, 2)
    f0, f1, f2 = force[0], force[1], force[2]
    axis, parent, jtype = kt.axis, kt.parent, kt.jtype
    j = b
    while j >= 0:
        inside = False
        for a in range(HEAD_CHAIN_ARR.shape[0]):
            if HEAD_CHAIN_ARR[a] == j:
                inside = True
        if inside:
            c0, c1, c2 = point_jac_column(axis, parent, jtype, WR, j, P0, P1, P2, Wp)
            t = tau[j]
            t += c0 * f0
            t += c1 * f1
            t += c2 * f2
            tau[j] = t
        j = parent[j]


@nb.njit(**_JIT)
def torque_at_head_k(kt, q, W_p_root, head, t, t2, W_start, support_right, free_floating, p, iv, head_body,
                     head_off, ref_off, WR, Wp, row, tau):
    """tau (n,) of Eq. 24 for the head point ``head`` (3,) [m, world]; WR, Wp: the world
    frames of ``q`` (root at the origin)."""
    n = q.shape[0]
    if row.shape[0] < n + ROW_EXTRA:
        raise ValueError("torque_at_head_k: row must hold n + ROW_EXTRA entries")
    # the reference, the force and psi in head axes in row's tail (nothing allocated a period)
    ref = row[n:n + 3]
    reference_k(q, W_p_root, t, t2, W_start, p, iv, ref_off, WR, Wp, ref)
    force = row[n + 3:n + 6]
    if iv[I_AXES] == 1:
        # head-fixed axes: psi and the force in the head frame, mapped back to W
        Hpsi = row[n + 6:n + 9]
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += WR[head_body, c, r] * (head[c] - ref[c])
            Hpsi[r] = acc
        Hf0 = p[P_KPX] * (p[P_PSIX] - Hpsi[0])
        Hf1 = p[P_KPY] * (p[P_PSIY] - Hpsi[1])
        Hf2 = p[P_KPZ] * (p[P_PSIZ] - Hpsi[2])
        for r in range(3):
            force[r] = WR[head_body, r, 0] * Hf0 + WR[head_body, r, 1] * Hf1 + WR[head_body, r, 2] * Hf2
    else:
        force[0] = p[P_KPX] * (p[P_PSIX] - (head[0] - ref[0]))
        force[1] = p[P_KPY] * (p[P_PSIY] - (head[1] - ref[1]))
        force[2] = p[P_KPZ] * (p[P_PSIZ] - (head[2] - ref[2]))
    for j in range(n):
        tau[j] = 0.0
    head_chain_torque(kt, WR, Wp, head_body, head_off, force, tau)
    tau[1] = 0.0
    # feedforward, Eqs. 18-23
    D = p[P_D]
    s = t - t2
    tau[2] += iv[I_ST2] * D * p[P_AT2] * math.sin(p[P_WT2] * s)
    tau[3] += iv[I_ST3] * D * (-p[P_AT3] + p[P_AT3] * math.sin(p[P_WT3] * s))
    if t < p[P_T5SW]:
        tau[5] += iv[I_ST5] * D * p[P_AT51] * math.cos(p[P_WT51] * s)
    else:
        tau[5] += iv[I_ST5] * D * p[P_AT52] * math.cos(p[P_WT52] * s)
    tau[6] += iv[I_ST6] * D * (-p[P_AT6] + p[P_AT6] * math.sin(p[P_WT6] * s))
    q7 = q[7]
    if free_floating and q7 <= p[P_Q7F]:
        tau[7] += iv[I_ST7] * D * p[P_AT71]
    elif (not free_floating) and q7 >= p[P_Q7C]:
        tau[7] += -iv[I_ST7] * D * p[P_AT72]
    else:
        tau[7] += iv[I_ST7] * D * p[P_AT73]
    w8 = D * p[P_AW8] * math.sin(p[P_WW8] * s)
    tau[8] += iv[I_SW8] * (w8 if support_right else -w8)
    tau[0] = 0.0
    tau[1] = 0.0
