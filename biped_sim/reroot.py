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

import numba as nb
import numpy as np

from .contact.frames import point_jac_row, point_world
from .kernel import _JIT, world_axis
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


def _carried_joints(old: KinematicTree, new: KinematicTree, q, qd) -> tuple[np.ndarray, np.ndarray]:
    """q, q_dot (n,) of ``new`` with the physical joints' angles and rates carried over from
    ``old`` (by joint name and sign); the root's y1 and q1 are left 0."""
    n = old.n
    anat = {old.joint_names[i]: (old.sign[i] * q[i], old.sign[i] * qd[i]) for i in range(2, n)}
    q_new = np.zeros(n)
    qd_new = np.zeros(n)
    for i in range(2, n):
        a, ad = anat[new.joint_names[i]]
        q_new[i] = new.sign[i] * a
        qd_new[i] = new.sign[i] * ad
    return q_new, qd_new


def reroot(old: KinematicTree, new: KinematicTree, *, q: np.ndarray, qd: np.ndarray,
           W_p_root: np.ndarray) -> Rerooted:
    """Map the state (q, qd) of ``old`` rooted at ``W_p_root`` onto the tree ``new``: the
    readable form, on :mod:`biped_sim.kinematics` (:func:`reroot_k` is the plant's)."""
    n = old.n
    q_new, qd_new = _carried_joints(old, new, q, qd)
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


@nb.njit(**_JIT)
def _pivot_motion(kt, qd, WR, Wp, b, off, row, out):
    """For body b of a tree whose world frames (ground frame at the origin) are WR, Wp:
    out[0] its pitch atan2(R21, R11) [rad], out[1:4] the position of its point ``off`` [m],
    out[4:7] that point's velocity [m/s], out[7] the body's angular velocity about x [rad/s]
    (row (n,) is scratch)."""
    n = qd.shape[0]
    R = WR[b]
    out[0] = math.atan2(R[2, 1], R[1, 1])
    P = out[1:4]
    point_world(WR, Wp, b, off, P)
    for comp in range(3):
        point_jac_row(kt, WR, Wp, b, off, comp, row)
        v = 0.0
        for j in range(n):
            v += row[j] * qd[j]
        out[4 + comp] = v
    wx = 0.0
    i = b
    while i >= 0:
        if kt.jtype[i] != 1:
            wx += world_axis(kt, WR, i)[0] * qd[i]
        i = kt.parent[i]
    out[7] = wx


def reroot_k(old: KinematicTree, new: KinematicTree, *, kt, q: np.ndarray, qd: np.ndarray, W_p_root: np.ndarray,
             WR: np.ndarray, Wp: np.ndarray) -> Rerooted:
    """:func:`reroot` from the compiled world frames WR (n, 3, 3), Wp (n, 3) of ``q`` in
    ``old`` (ground frame at the origin, as :func:`biped_sim.contact.frames_at` leaves them;
    ``kt`` old's packed tree): the same state to rounding, at about 30 us instead of 0.6 ms
    (the plant's exchanges and repivots; ``test/test_contact.py`` compares the two)."""
    q_new, qd_new = _carried_joints(old, new, q, qd)
    b_old = old.body_names.index(new.body_names[1])
    b_pt, off = old.point(f"{new.root.side}_{new.root.pivot}")
    assert b_pt == b_old
    out = np.empty(8)
    _pivot_motion(kt, np.ascontiguousarray(qd, dtype=float), WR, Wp, np.int64(b_old),
                  np.ascontiguousarray(off, dtype=float), np.empty(old.n), out)
    q_new[1] = out[0]
    qd_new[1] = out[7]
    qd_new[0] = out[5]
    return Rerooted(q=q_new, qd=qd_new, W_p_root=np.asarray(W_p_root, dtype=float) + out[1:4],
                    lost_pivot_vz=float(out[6]))
