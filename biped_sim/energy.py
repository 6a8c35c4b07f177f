"""Energies of the paper's section IV (Eqs. 25-31) as functions of the state.

E_p (Eq. 27) uses each link's centre-of-mass height above the floor z = 0 (Eq. 26:
the COM at the middle of the link's joint-to-joint segment, which is where
:mod:`biped_sim.body` puts it); E_k (Eq. 28) is the rotational and E_v (Eq. 29) the
translational kinetic energy, both in the world frame; E_Q = E_p + E_k + E_v (Eq. 30).
The time integrals (E_input of Eq. 25 and the viscous loss) are accumulated by the
integrator itself (:func:`biped_sim.kernel.rk4_step`) with the same stages as the
state, so that the energy balance closes to the integrator's order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
