"""Public dynamics API (Eq. 15): M(q), h + g, inverse and forward dynamics, the step.

    M(q) q_ddot + h(q, q_dot) + g(q) + D q_dot = tau          (Eq. 15)

:class:`Dynamics` wraps the compiled kernel (:mod:`biped_sim.kernel`) for one tree;
``backend="reference"`` uses the readable Newton-Euler of :mod:`biped_sim.newton_euler`
instead (slow; for tests and for reading).  Coordinates may be locked, which is how
the contact modes change the dimension of the equations:

=================  ==============  ====================================
mode               locked          free
=================  ==============  ====================================
surface contact    y1, q1          q2..q17
point contact      y1              q1 (tau_1 = 0), q2..q17
slip (surface)     q1              y1 (Eq. 14), q2..q17
slip (point)       --              y1, q1, q2..q17
=================  ==============  ====================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from . import kernel as K
from . import newton_euler as ne
from .errors import StateError
from .tree import COORD_NAMES, KinematicTree

LOCK_SURFACE = ("y1", "q1")
LOCK_POINT = ("y1",)
LOCK_SLIP = ("q1",)
LOCK_NONE = ()


def free_indices(n: int, locked: Iterable) -> np.ndarray:
    """Indices of the free coordinates given locked names (``"y1"``, ``"q1"``...) or indices."""
    lk = set()
    for c in locked:
        if isinstance(c, str):
            if c not in COORD_NAMES:
                raise StateError(f"unknown coordinate {c!r}; known: {COORD_NAMES}")
            lk.add(COORD_NAMES.index(c))
        else:
            lk.add(int(c))
    return np.array([i for i in range(n) if i not in lk], dtype=np.int64)


def _vec(name: str, v, n: int) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype=np.float64)
    if a.shape != (n,):
        raise StateError(f"{name} must have shape ({n},), got {a.shape}")
    return a


@dataclass
class StepResult:
    """State after a step and the energy integrated over it [J]."""
    q: np.ndarray
    qd: np.ndarray
    input_energy: float
    viscous_loss: float


class Dynamics:
    """Dynamics of one tree.  Not thread-safe (it owns a kernel workspace)."""

    def __init__(self, tree: KinematicTree, *, backend: str = "kernel"):
        if backend not in ("kernel", "reference"):
            raise ValueError(f"backend must be 'kernel' or 'reference', got {backend!r}")
        self.tree = tree
        self.backend = backend
        self.n = tree.n
        self.kt = K.pack(tree)
        self.ws = K.workspace(self.n)

    def mass_matrix(self, *, q) -> np.ndarray:
        """M(q) (n, n) [kg, kg m, kg m^2]."""
        q = _vec("q", q, self.n)
        if self.backend == "reference":
            return ne.mass_matrix(self.tree, q=q)
        return K.mass_matrix_k(self.kt, q, self.ws)

    def bias(self, *, q, qd) -> np.ndarray:
        """h(q, q_dot) + g(q) (n,) [N, N m]; no joint friction."""
        q, qd = _vec("q", q, self.n), _vec("qd", qd, self.n)
        if self.backend == "reference":
            return ne.bias(self.tree, q=q, qd=qd)
        return K.bias_k(self.kt, q, qd, self.ws)

    def inverse_dynamics(self, *, q, qd, qdd, friction: bool = True) -> np.ndarray:
        """tau (n,) of Eq. 15 for a motion; ``friction`` includes D q_dot."""
        q, qd, qdd = _vec("q", q, self.n), _vec("qd", qd, self.n), _vec("qdd", qdd, self.n)
        if self.backend == "reference":
            return ne.inverse_dynamics(self.tree, q=q, qd=qd, qdd=qdd, damping=friction)
        M = self.mass_matrix(q=q)
        return M @ qdd + self.bias(q=q, qd=qd) + (self.tree.damping * qd if friction else 0.0)

    def forward_dynamics(self, *, q, qd, tau, locked=LOCK_NONE, friction: bool = True) -> np.ndarray:
        """q_ddot (n,) solving Eq. 15 for the free coordinates; locked ones get 0."""
        q, qd, tau = _vec("q", q, self.n), _vec("qd", qd, self.n), _vec("tau", tau, self.n)
        free = free_indices(self.n, locked)
        if self.backend == "reference":
            M = ne.mass_matrix(self.tree, q=q)
            rhs = tau - ne.bias(self.tree, q=q, qd=qd) - (self.tree.damping * qd if friction else 0.0)
            out = np.zeros(self.n)
            out[free] = np.linalg.solve(M[np.ix_(free, free)], rhs[free])
            return out
        out = np.zeros(self.n)
        if not K.forward_dynamics_k(self.kt, q, qd, tau, free, 1.0 if friction else 0.0, self.ws, out):
            raise StateError("M(q) restricted to the free coordinates is not positive definite")
        return out

    def step(self, *, q, qd, tau, dt: float, locked=LOCK_NONE, friction: bool = True,
             n_steps: int = 1) -> StepResult:
        """Advance ``n_steps`` RK4 steps of ``dt`` [s] under constant ``tau`` (copies the state)."""
        q = _vec("q", q, self.n).copy()
        qd = _vec("qd", qd, self.n).copy()
        tau = _vec("tau", tau, self.n)
        free = free_indices(self.n, locked)
        books = np.zeros(2)
        done = K.rk4_run(self.kt, q, qd, tau, free, 1.0 if friction else 0.0, float(dt), int(n_steps),
                         self.ws, books)
        if done != n_steps:
            raise StateError(f"M(q) lost positive definiteness after {done} of {n_steps} steps")
        return StepResult(q=q, qd=qd, input_energy=float(books[0]), viscous_loss=float(books[1]))
