"""Visual Lifting feedback (paper Eqs. 16-17): tau_h = J_h(q)^T K_p dpsi.

psi is the position of a head point (``head_top`` or ``head_centre``) relative to a
reference on the supporting foot, with world-parallel axes (or head-fixed axes, an
open choice the model card reports as falling).  The reference restarts at every
support exchange and may slide from the old to the new support foot over
``slide_time`` seconds.  Only position is used (the paper: "only position is
discussed in this study").  J_h spans q1, q2, q3, q4, q8, q9, q10, q17 (Eq. 17); the
torque on joint 1, the passive contact pivot, is zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biped_sim.kinematics import forward_kinematics, point_jacobian, point_position
from biped_sim.tree import HEAD_CHAIN, KinematicTree

from .params import ControlParams


@dataclass(frozen=True)
class Reference:
    """Where psi is measured from: ``W_p_start`` [m] (3,) the reference at the last
    exchange (the old support's point), ``t2`` [s] the exchange time."""
    W_p_start: np.ndarray
    t2: float


def support_reference(tree: KinematicTree, *, q, W_p_root, params: ControlParams, frames=None) -> np.ndarray:
    """World position (3,) [m] of psi's reference on the current support foot (+ forward offset).

    The reference is the floor point under the chosen foot point (toe, ankle, heel or
    the contact pivot): psi_d,z = 2.30 m is then a height above the floor, and the
    lifting force Kp_z (2.30 - z_head) is the model card's ~1.05 body weights for the
    head top of the upright robot, whichever point of the foot psi is measured from.
    """
    side = tree.root.side
    kind = params.psi_reference
    W_root = np.asarray(W_p_root, dtype=float)
    if kind == "contact_point":
        W_p = W_root + np.array([0.0, q[0], 0.0])
    else:
        W_p = point_position(tree, q=q, point=f"{side}_{kind}", W_p_root=W_p_root, frames=frames).copy()
        W_p[2] = W_root[2]
    return W_p + np.array([0.0, params.psi_offset, 0.0])


def reference_point(tree: KinematicTree, *, q, W_p_root, t: float, ref: Reference, params: ControlParams,
                    frames=None) -> np.ndarray:
    """The (possibly sliding) reference W_p_ref(t) [m] (3,)."""
    W_now = support_reference(tree, q=q, W_p_root=W_p_root, params=params, frames=frames)
    T = params.slide_time
    a = 1.0 if T <= 0.0 else min(max((t - ref.t2) / T, 0.0), 1.0)
    return ref.W_p_start + a * (W_now - ref.W_p_start)


def visual_lifting_torque(tree: KinematicTree, *, q, W_p_root, t: float, ref: Reference,
                          params: ControlParams, W_p_head=None, W_R_head=None) -> np.ndarray:
    """tau_h (n,) [N m] of Eq. 17.  ``W_p_head``/``W_R_head`` override the head pose (a
    measurement); by default the true pose from the state (the paper's assumption)."""
    fr = forward_kinematics(tree, q=q, W_p_root=W_p_root)
    b, off = tree.point(params.psi_point)
    if W_p_head is None:
        W_p_head = fr.W_p[b] + fr.W_R[b] @ off
        W_R_head = fr.W_R[b]
    W_p_ref = reference_point(tree, q=q, W_p_root=W_p_root, t=t, ref=ref, params=params, frames=fr)
    kp = np.asarray(params.kp)
    psi_d = np.asarray(params.psi_desired)
    if params.psi_axes == "head_fixed":
        H_psi = W_R_head.T @ (W_p_head - W_p_ref)
        W_force = W_R_head @ (kp * (psi_d - H_psi))
    else:
        W_force = kp * (psi_d - (W_p_head - W_p_ref))          # K_p dpsi (Eq. 17)
    J = point_jacobian(tree, q=q, point=params.psi_point, frames=fr)
    Jh = np.zeros_like(J)
    Jh[:, list(HEAD_CHAIN)] = J[:, list(HEAD_CHAIN)]
    tau = Jh.T @ W_force
    tau[1] = 0.0          # joint 1 is a free (non-holonomic) joint: no input torque
    return tau
