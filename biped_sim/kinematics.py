"""Forward kinematics, velocities and point Jacobians of the tree (reference numpy path).

Frames follow :mod:`biped_sim.tree`: ``W_`` quantities are in the world frame.
``W_p_root`` [m] (3,) is where the tree's ground frame sits in the world (the support
contact point at ``y1 = 0``); it defaults to the zero-pose contact point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tree import PRISMATIC, KinematicTree


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


@dataclass(frozen=True)
class Frames:
    """World poses of every body: ``W_R`` (n,3,3), ``W_p`` (n,3) frame origins, ``W_com`` (n,3) [m]."""
    W_R: np.ndarray
    W_p: np.ndarray
    W_com: np.ndarray


@dataclass(frozen=True)
class Velocities:
    """World angular velocity ``W_omega`` (n,3) [rad/s], COM velocity ``W_v_com`` (n,3) [m/s],
    origin velocity ``W_v`` (n,3) [m/s] of every body."""
    W_omega: np.ndarray
    W_v_com: np.ndarray
    W_v: np.ndarray


def _root(tree: KinematicTree, W_p_root) -> np.ndarray:
    return tree.W_p_root0 if W_p_root is None else np.asarray(W_p_root, dtype=float)


def forward_kinematics(tree: KinematicTree, *, q: np.ndarray, W_p_root=None) -> Frames:
    """Poses of all bodies for coordinates ``q`` (n,) [m, rad]."""
    n = tree.n
    W_R = np.zeros((n, 3, 3))
    W_p = np.zeros((n, 3))
    W_com = np.zeros((n, 3))
    base = _root(tree, W_p_root)
    for i in range(n):
        p = tree.parent[i]
        R_p = np.eye(3) if p < 0 else W_R[p]
        o_p = base if p < 0 else W_p[p]
        if tree.jtype[i] == PRISMATIC:
            W_R[i] = R_p
            W_p[i] = o_p + R_p @ (tree.p_hat[i] + tree.axis[i] * q[i])
        else:
            W_R[i] = R_p @ rotation(tree.axis[i], q[i])
            W_p[i] = o_p + R_p @ tree.p_hat[i]
        W_com[i] = W_p[i] + W_R[i] @ tree.com[i]
    return Frames(W_R=W_R, W_p=W_p, W_com=W_com)


def velocities(tree: KinematicTree, *, q: np.ndarray, qd: np.ndarray, frames: Frames | None = None) -> Velocities:
    """World velocities of all bodies for ``q`` (n,) and ``qd`` (n,) [m/s, rad/s]."""
    fr = frames or forward_kinematics(tree, q=q)
    n = tree.n
    W_w = np.zeros((n, 3))
    W_v = np.zeros((n, 3))
    for i in range(n):
        p = tree.parent[i]
        w_p = np.zeros(3) if p < 0 else W_w[p]
        v_p = np.zeros(3) if p < 0 else W_v[p]
        o_p = fr.W_p[i] if p < 0 else fr.W_p[p]
        R_p = np.eye(3) if p < 0 else fr.W_R[p]
        W_a = R_p @ tree.axis[i]
        v = v_p + np.cross(w_p, fr.W_p[i] - o_p)
        if tree.jtype[i] == PRISMATIC:
            W_w[i] = w_p
            W_v[i] = v + W_a * qd[i]
        else:
            W_w[i] = w_p + W_a * qd[i]
            W_v[i] = v
    W_v_com = W_v + np.cross(W_w, fr.W_com - fr.W_p)
    return Velocities(W_omega=W_w, W_v_com=W_v_com, W_v=W_v)


def ancestors(tree: KinematicTree, body: int) -> list[int]:
    """Indices of the joints between the ground and ``body`` (inclusive), root first."""
    chain = []
    i = body
    while i >= 0:
        chain.append(i)
        i = tree.parent[i]
    return chain[::-1]


def point_position(tree: KinematicTree, *, q: np.ndarray, point: str, W_p_root=None,
                   frames: Frames | None = None) -> np.ndarray:
    """World position (3,) [m] of a named point (``head_top``, ``left_toe``, ``free_heel`` ...)."""
    fr = frames or forward_kinematics(tree, q=q, W_p_root=W_p_root)
    b, off = tree.point(point)
    return fr.W_p[b] + fr.W_R[b] @ off


def body_point_jacobian(tree: KinematicTree, *, q: np.ndarray, body: int, B_offset: np.ndarray,
                        frames: Frames | None = None) -> np.ndarray:
    """3 x n Jacobian [m/rad or 1] of a point fixed in ``body`` (offset in the body frame), W axes."""
    fr = frames or forward_kinematics(tree, q=q)
    W_pt = fr.W_p[body] + fr.W_R[body] @ np.asarray(B_offset, dtype=float)
    J = np.zeros((3, tree.n))
    for j in ancestors(tree, body):
        p = tree.parent[j]
        R_p = np.eye(3) if p < 0 else fr.W_R[p]
        W_a = R_p @ tree.axis[j]
        J[:, j] = W_a if tree.jtype[j] == PRISMATIC else np.cross(W_a, W_pt - fr.W_p[j])
    return J


def point_jacobian(tree: KinematicTree, *, q: np.ndarray, point: str, frames: Frames | None = None) -> np.ndarray:
    """3 x n position Jacobian of a named point; ``point='head_top'`` gives J_h of Eq. 17
    (its non-zero columns are exactly the head chain q1..q4, q8, q9, q10, q17, plus y1)."""
    b, off = tree.point(point)
    return body_point_jacobian(tree, q=q, body=b, B_offset=off, frames=frames)
