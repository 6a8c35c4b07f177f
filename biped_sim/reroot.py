"""Support exchange by re-rooting the tree at another foot (or another pivot of the same foot).

Every link keeps its world pose and velocity: the joints between links are physical,
so their anatomical angles and rates carry over (tree angle = sign * anatomical angle,
:mod:`biped_sim.tree`); the new root's pivot coordinate q1 is the new support foot's
pitch in the world, its rate the foot's world angular velocity about x; the slip
coordinate restarts at y1 = 0 with the tree's ground frame placed at the new pivot
(``W_p_root``), its rate the pivot's forward velocity.  The only motion a tree rooted
at a floor contact cannot carry is a vertical velocity of the new pivot, which a
sticking contact does not have; it is returned so callers can check it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics import body_point_jacobian, forward_kinematics
from .tree import KinematicTree


@dataclass(frozen=True)
class Rerooted:
    """State in the new tree: ``q``, ``qd`` (n,), ``W_p_root`` (3,) [m], and the vertical
    velocity [m/s] of the new pivot that the new tree cannot represent (0 when sticking)."""
    q: np.ndarray
    qd: np.ndarray
    W_p_root: np.ndarray
    lost_pivot_vz: float


def reroot(old: KinematicTree, new: KinematicTree, *, q: np.ndarray, qd: np.ndarray,
           W_p_root: np.ndarray) -> Rerooted:
    """Map the state (q, qd) of ``old`` rooted at ``W_p_root`` onto the tree ``new``."""
    n = old.n
    anat = {old.joint_names[i]: (old.sign[i] * q[i], old.sign[i] * qd[i]) for i in range(2, n)}
    q_new = np.zeros(n)
    qd_new = np.zeros(n)
    for i in range(2, n):
        a, ad = anat[new.joint_names[i]]
        q_new[i] = new.sign[i] * a
        qd_new[i] = new.sign[i] * ad
    foot = new.body_names[1]
    b_old = old.body_names.index(foot)
    fr = forward_kinematics(old, q=q, W_p_root=W_p_root)
    R = fr.W_R[b_old]
    q_new[1] = math.atan2(R[2, 1], R[1, 1])
    pivot = f"{new.root.side}_{new.root.pivot}"
    b_pt, off = old.point(pivot)
    assert b_pt == b_old
    W_pivot = fr.W_p[b_old] + R @ off
    J = body_point_jacobian(old, q=q, body=b_old, B_offset=off, frames=fr)
    v_pivot = J @ qd
    # world angular velocity of the foot about x: sum of the x-axis rates along its chain
    Jw = np.zeros(n)
    i = b_old
    while i >= 0:
        p = old.parent[i]
        R_p = np.eye(3) if p < 0 else fr.W_R[p]
        if old.jtype[i] != 1:
            Jw[i] = (R_p @ old.axis[i])[0]
        i = p
    qd_new[1] = float(Jw @ qd)
    qd_new[0] = float(v_pivot[1])
    q_new[0] = 0.0
    return Rerooted(q=q_new, qd=qd_new, W_p_root=W_pivot.copy(), lost_pivot_vz=float(v_pivot[2]))
