"""Reference Newton-Euler inverse dynamics of the paper (Eqs. 1-15), readable numpy.

This is the readable path the compiled kernel (:mod:`biped_sim.kernel`) is tested
against.  It follows the paper's recursion literally, in each link's own frame
Sigma_i:

* forward pass, revolute joint (Eqs. 1-4)::

      w_i   = R^T w_p + e q_dot_i
      wd_i  = R^T wd_p + e q_ddot_i + w_i x (e q_dot_i)
      pdd_i = R^T (pdd_p + wd_p x p_hat_i + w_p x (w_p x p_hat_i))
      sdd_i = pdd_i + wd_i x s_hat_i + w_i x (w_i x s_hat_i)

* forward pass, prismatic joint (the slip joint y1, Eqs. 5-8), R = I and
  ``p_hat_i`` includes the current slide ``e y1``::

      w_i = R^T w_p,  wd_i = R^T wd_p
      pdd_i = R^T (pdd_p + wd_p x p_hat_i + w_p x (w_p x p_hat_i)) + 2 w_i x (e q_dot_i) + e q_ddot_i

* backward pass (Eqs. 9-12), summing over every child c, which is how the branches
  at link 4 (children 5 and 8) and link 10 (children 11, 14, 17) enter (Eqs. 11-12)::

      f_i = sum_c R_c f_c + m_i sdd_i
      n_i = sum_c (R_c n_c + p_hat_c x R_c f_c) + I_i wd_i + w_i x (I_i w_i) + s_hat_i x (m_i sdd_i)

* joint torque (Eq. 13) ``tau_i = e^T n_i + d_i q_dot_i``; slip force (Eq. 14)
  ``tau_1 = e^T f_1 + k_f1 y1_dot``.

The extracted text of Eq. 10 reads ``R f`` where the moment ``R n`` belongs and a
``s_dot x m s_dot`` term where the moment of the COM force ``s_hat x m s_ddot``
belongs; we implement the standard (Luh-Walker-Paul) form above, which the paper's
Eq. 12 for the branch confirms.  Gravity enters as an upward acceleration g of the
ground frame.  With ``q_dot = 0`` and unit accelerations the same recursion gives
the columns of M(q) (the "extended NE" construction of Eq. 15).
"""

from __future__ import annotations

import numpy as np

from .kinematics import rotation
from .tree import PRISMATIC, KinematicTree


def inverse_dynamics(tree: KinematicTree, *, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                     gravity: bool = True, damping: bool = True) -> np.ndarray:
    """Generalised forces tau (n,) [N m, N for y1] of Eq. 15 for ``q, qd, qdd`` (n,).

    ``gravity=False`` drops g(q); ``damping=False`` drops D q_dot.
    """
    n = tree.n
    g = tree.gravity if gravity else 0.0
    R = np.zeros((n, 3, 3))          # parent_R_i
    p_hat = np.zeros((n, 3))         # joint origin in the parent frame, current slide included
    w = np.zeros((n, 3))
    wd = np.zeros((n, 3))
    pdd = np.zeros((n, 3))
    sdd = np.zeros((n, 3))
    for i in range(n):
        e = tree.axis[i]
        par = tree.parent[i]
        if par < 0:
            w_p, wd_p, pdd_p = np.zeros(3), np.zeros(3), np.array([0.0, 0.0, g])
        else:
            w_p, wd_p, pdd_p = w[par], wd[par], pdd[par]
        if tree.jtype[i] == PRISMATIC:
            R[i] = np.eye(3)
            p_hat[i] = tree.p_hat[i] + e * q[i]
            Rt = R[i].T
            w[i] = Rt @ w_p                                                     # Eq. 5
            wd[i] = Rt @ wd_p                                                   # Eq. 6
            pdd[i] = (Rt @ (pdd_p + np.cross(wd_p, p_hat[i]) + np.cross(w_p, np.cross(w_p, p_hat[i])))
                      + 2.0 * np.cross(Rt @ w_p, e * qd[i]) + e * qdd[i])      # Eq. 7
        else:
            R[i] = rotation(e, q[i])
            p_hat[i] = tree.p_hat[i]
            Rt = R[i].T
            w[i] = Rt @ w_p + e * qd[i]                                         # Eq. 1
            wd[i] = Rt @ wd_p + e * qdd[i] + np.cross(w[i], e * qd[i])          # Eq. 2
            pdd[i] = Rt @ (pdd_p + np.cross(wd_p, p_hat[i]) + np.cross(w_p, np.cross(w_p, p_hat[i])))  # Eq. 3
        s = tree.com[i]
        sdd[i] = pdd[i] + np.cross(wd[i], s) + np.cross(w[i], np.cross(w[i], s))  # Eqs. 4, 8

    f = np.zeros((n, 3))
    nn = np.zeros((n, 3))
    tau = np.zeros(n)
    for i in range(n - 1, -1, -1):
        m, s, I = tree.mass[i], tree.com[i], tree.inertia[i]
        fi = m * sdd[i]                                                         # Eq. 9
        ni = I @ wd[i] + np.cross(w[i], I @ w[i]) + np.cross(s, m * sdd[i])     # Eq. 10
        for c in tree.children(i):                                              # Eqs. 11-12 at branches
            Rf = R[c] @ f[c]
            fi = fi + Rf
            ni = ni + R[c] @ nn[c] + np.cross(p_hat[c], Rf)
        f[i], nn[i] = fi, ni
        e = tree.axis[i]
        gen = e @ fi if tree.jtype[i] == PRISMATIC else e @ ni                  # Eqs. 13, 14
        tau[i] = gen + (tree.damping[i] * qd[i] if damping else 0.0)
    return tau


def mass_matrix(tree: KinematicTree, *, q: np.ndarray) -> np.ndarray:
    """Inertia matrix M(q) (n,n) of Eq. 15, column j = inverse dynamics with q_ddot = e_j."""
    n = tree.n
    zero = np.zeros(n)
    M = np.zeros((n, n))
    for j in range(n):
        ej = np.zeros(n)
        ej[j] = 1.0
        M[:, j] = inverse_dynamics(tree, q=q, qd=zero, qdd=ej, gravity=False, damping=False)
    return M


def bias(tree: KinematicTree, *, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """h(q, q_dot) + g(q) (n,) of Eq. 15 (no joint friction)."""
    return inverse_dynamics(tree, q=q, qd=qd, qdd=np.zeros(tree.n), damping=False)
