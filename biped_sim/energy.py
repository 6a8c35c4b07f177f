"""Energies of the paper's section IV (Eqs. 25-31) as functions of the state.

E_p (Eq. 27) uses each link's centre-of-mass height above the floor z = 0 (Eq. 26:
the COM at the middle of the link's joint-to-joint segment, which is where
:mod:`biped_sim.body` puts it); E_k (Eq. 28) is the rotational and E_v (Eq. 29) the
translational kinetic energy, both in the world frame; E_Q = E_p + E_k + E_v (Eq. 30).
The time integrals (E_input of Eq. 25 and the viscous loss) are accumulated by the
integrator itself (:func:`biped_sim.kernel.rk4_step`) with the same stages as the
state, so that the energy balance closes to the integrator's order.

:func:`link_energies` is the readable numpy form; :func:`link_energies_packed` computes the
same energies compiled (the plant's books check every second and its ``/energy`` messages
take it: 2 ms of Python each time otherwise), equal to rounding (``test/test_dynamics.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from .contact.frames import world_from_joints
from .kernel import _JIT, _joint_transforms, world_axis
from .kinematics import forward_kinematics, velocities
from .tree import KinematicTree


@dataclass(frozen=True)
class LinkEnergies:
    """Per-link energies [J], each (n,): potential ``E_p`` (Eq. 27), rotational ``E_k``
    (Eq. 28), translational ``E_v`` (Eq. 29); totals as properties."""
    E_p_links: np.ndarray
    E_k_links: np.ndarray
    E_v_links: np.ndarray

    @property
    def E_p(self) -> float:
        return float(self.E_p_links.sum())

    @property
    def E_k(self) -> float:
        return float(self.E_k_links.sum())

    @property
    def E_v(self) -> float:
        return float(self.E_v_links.sum())

    @property
    def E_Q(self) -> float:
        """Mechanical energy E_Q = E_p + E_k + E_v (Eq. 30) [J]."""
        return self.E_p + self.E_k + self.E_v


def link_energies(tree: KinematicTree, *, q: np.ndarray, qd: np.ndarray, W_p_root=None) -> LinkEnergies:
    """Energies of every link for state ``q, qd`` (n,) with the tree's ground at ``W_p_root`` (3,) [m]."""
    fr = forward_kinematics(tree, q=q, W_p_root=W_p_root)
    v = velocities(tree, q=q, qd=qd, frames=fr)
    E_p = tree.mass * tree.gravity * fr.W_com[:, 2]
    W_I = np.einsum("nij,njk,nlk->nil", fr.W_R, tree.inertia, fr.W_R)
    E_k = 0.5 * np.einsum("ni,nij,nj->n", v.W_omega, W_I, v.W_omega)
    E_v = 0.5 * tree.mass * np.einsum("ni,ni->n", v.W_v_com, v.W_v_com)
    return LinkEnergies(E_p_links=E_p, E_k_links=E_k, E_v_links=E_v)


def link_energies_packed(kt, *, q: np.ndarray, qd: np.ndarray, W_p_root) -> LinkEnergies:
    """:func:`link_energies` for the packed tree ``kt`` (:func:`biped_sim.kernel.pack`), compiled."""
    n = q.shape[0]
    out = np.empty((3, n))
    _link_energies_k(kt, np.ascontiguousarray(q, dtype=np.float64), np.ascontiguousarray(qd, dtype=np.float64),
                     float(W_p_root[2]), out)
    return LinkEnergies(E_p_links=out[0], E_k_links=out[1], E_v_links=out[2])


@nb.njit(**_JIT)
def _link_energies_k(kt, q, qd, root_z, out):
    """out[0] E_p, out[1] E_k, out[2] E_v (n,) [J] of every link; root_z [m] the world height
    of the tree's ground frame.  The formulas of :func:`link_energies`, in world axes."""
    n = q.shape[0]
    R = np.empty((n, 3, 3))
    ph = np.empty((n, 3))
    WR = np.empty((n, 3, 3))
    Wp = np.empty((n, 3))
    w = np.zeros((n, 3))
    v = np.zeros((n, 3))
    _joint_transforms(kt, q, R, ph)
    world_from_joints(kt, R, ph, WR, Wp)
    g = kt.gravity
    for i in range(n):
        p = kt.parent[i]
        a0, a1, a2 = world_axis(kt, WR, i)
        if p < 0:
            wp0 = wp1 = wp2 = 0.0
            vo0 = vo1 = vo2 = 0.0
        else:
            wp0, wp1, wp2 = w[p, 0], w[p, 1], w[p, 2]
            d0, d1, d2 = Wp[i, 0] - Wp[p, 0], Wp[i, 1] - Wp[p, 1], Wp[i, 2] - Wp[p, 2]
            vo0 = v[p, 0] + (wp1 * d2 - wp2 * d1)
            vo1 = v[p, 1] + (wp2 * d0 - wp0 * d2)
            vo2 = v[p, 2] + (wp0 * d1 - wp1 * d0)
        s = qd[i]
        if kt.jtype[i] == 1:
            w[i, 0], w[i, 1], w[i, 2] = wp0, wp1, wp2
            v[i, 0], v[i, 1], v[i, 2] = vo0 + a0 * s, vo1 + a1 * s, vo2 + a2 * s
        else:
            w[i, 0], w[i, 1], w[i, 2] = wp0 + a0 * s, wp1 + a1 * s, wp2 + a2 * s
            v[i, 0], v[i, 1], v[i, 2] = vo0, vo1, vo2
        Ri = WR[i]
        c0, c1, c2 = kt.com[i, 0], kt.com[i, 1], kt.com[i, 2]
        r0 = Ri[0, 0] * c0 + Ri[0, 1] * c1 + Ri[0, 2] * c2
        r1 = Ri[1, 0] * c0 + Ri[1, 1] * c1 + Ri[1, 2] * c2
        r2 = Ri[2, 0] * c0 + Ri[2, 1] * c1 + Ri[2, 2] * c2
        m = kt.mass[i]
        out[0, i] = m * g * (root_z + Wp[i, 2] + r2)
        w0, w1, w2 = w[i, 0], w[i, 1], w[i, 2]
        # the rotational energy in the body's axes: (R^T w)^T I (R^T w)
        b0 = Ri[0, 0] * w0 + Ri[1, 0] * w1 + Ri[2, 0] * w2
        b1 = Ri[0, 1] * w0 + Ri[1, 1] * w1 + Ri[2, 1] * w2
        b2 = Ri[0, 2] * w0 + Ri[1, 2] * w1 + Ri[2, 2] * w2
        I = kt.inertia[i]
        out[1, i] = 0.5 * (b0 * (I[0, 0] * b0 + I[0, 1] * b1 + I[0, 2] * b2)
                           + b1 * (I[1, 0] * b0 + I[1, 1] * b1 + I[1, 2] * b2)
                           + b2 * (I[2, 0] * b0 + I[2, 1] * b1 + I[2, 2] * b2))
        vc0 = v[i, 0] + (w1 * r2 - w2 * r1)
        vc1 = v[i, 1] + (w2 * r0 - w0 * r2)
        vc2 = v[i, 2] + (w0 * r1 - w1 * r0)
        out[2, i] = 0.5 * m * (vc0 * vc0 + vc1 * vc1 + vc2 * vc2)


def mechanical_energy(tree: KinematicTree, *, q: np.ndarray, qd: np.ndarray, W_p_root=None) -> float:
    """E_Q (Eq. 30) [J]."""
    return link_energies(tree, q=q, qd=qd, W_p_root=W_p_root).E_Q


def input_power(*, tau: np.ndarray, qd: np.ndarray) -> float:
    """Instantaneous input power sum_i tau_i q_dot_i [W], the integrand of Eq. 25."""
    return float(np.dot(tau, qd))


def viscous_power(tree: KinematicTree, *, qd: np.ndarray) -> float:
    """Power dissipated by joint viscous friction q_dot^T D q_dot [W] (D of Eq. 15)."""
    return float(np.dot(tree.damping * qd, qd))


def energy_utilization(*, E_Q: float, E_input: float) -> float:
    """eta = E_Q / E_input (Eq. 31); NaN when no energy was put in."""
    return float(E_Q / E_input) if E_input != 0.0 else float("nan")
