"""Pinocchio as an independent reference for the tree dynamics (tests and benchmarks only).

The support-foot-rooted URDF of :mod:`biped_sim.urdf` is loaded with
``pinocchio.buildModelFromXML`` (fixed base at the ``world`` link, gravity
``(0, 0, -g)`` of the model).  Its joints are 1-DoF (``slip`` prismatic, the rest
revolute), so ``nq == nv == 18`` and tree coordinate ``i`` lives at pinocchio index
``idx[i]`` of both ``q`` and ``v``.  Pinocchio orders sibling subtrees by joint name,
so ``idx`` is not the identity; it is built from the joint names of
:func:`biped_sim.urdf.tree_joint_order`.

Pinocchio is an optional dependency: importing this module raises ImportError when
it is missing.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio

from .urdf import _parse_root, tree_joint_order, urdf_string


def build_pinocchio(model, root="left_foot", *, pivot: str = "toe"):
    """``(pin_model, pin_data, idx)`` for the tree rooted at ``root`` (``'left_foot'``/``'right_foot'``).

    ``idx`` (18,) int: pinocchio ``q``/``v`` index of tree coordinate ``i``.
    """
    pm = pinocchio.buildModelFromXML(urdf_string(model, root=root, pivot=pivot))
    pm.gravity.linear = np.array([0.0, 0.0, -model.config.gravity])
    if pm.nq != pm.nv:
        raise RuntimeError(f"expected 1-DoF joints only, got nq={pm.nq}, nv={pm.nv}")
    idx = []
    for name in tree_joint_order(model, root, pivot=pivot):
        jid = pm.getJointId(name)
        if jid >= pm.njoints:
            raise RuntimeError(f"joint {name!r} missing from the pinocchio model")
        iq, iv = pm.idx_qs[jid], pm.idx_vs[jid]
        if iq != iv or pm.nqs[jid] != 1:
            raise RuntimeError(f"joint {name!r}: unexpected q/v layout")
        idx.append(iv)
    idx = np.array(idx, dtype=np.int64)
    if sorted(idx.tolist()) != list(range(pm.nv)):
        raise RuntimeError("tree coordinates do not cover the pinocchio model")
    idx.setflags(write=False)
    return pm, pm.createData(), idx


def to_pin(idx: np.ndarray, x_tree) -> np.ndarray:
    """A tree-ordered vector (18,) in pinocchio order."""
    out = np.empty(len(idx))
    out[idx] = np.asarray(x_tree, dtype=float)
    return out


def to_tree(idx: np.ndarray, x_pin) -> np.ndarray:
    """A pinocchio-ordered vector (18,) in tree order."""
    return np.asarray(x_pin, dtype=float)[idx]


def _sym_crba(pm, pd, q_pin) -> np.ndarray:
    pinocchio.crba(pm, pd, q_pin)
    M = np.array(pd.M)
    return np.triu(M) + np.triu(M, 1).T       # crba fills the upper triangle only


def M_pin(pm, pd, idx, q) -> np.ndarray:
    """Inertia matrix M(q) (18,18) in tree order, from tree-ordered ``q``."""
    M = _sym_crba(pm, pd, to_pin(idx, q))
    return M[np.ix_(idx, idx)]


def bias_pin(pm, pd, idx, q, qd) -> np.ndarray:
    """h(q, qd) + g(q) (18,) in tree order (``pinocchio.nonLinearEffects``; no joint damping)."""
    nle = pinocchio.nonLinearEffects(pm, pd, to_pin(idx, q), to_pin(idx, qd))
    return to_tree(idx, nle)


def forward_point(pm, pd, idx, q, frame: str) -> np.ndarray:
    """World position (3,) [m] of the URDF frame ``frame`` (e.g. ``head_top``) at tree-ordered ``q``."""
    pinocchio.framesForwardKinematics(pm, pd, to_pin(idx, q))
    return np.array(pd.oMf[pm.getFrameId(frame)].translation)


def pinocchio_step(pm, pd, q, v, tau, dt):
    """One semi-implicit Euler step in *pinocchio order*: ``(q_next, v_next)``.

    ``a = M(q)^-1 (tau - nle(q, v))`` with M from crba (symmetrised) and nle from
    nonLinearEffects; ``v_next = v + dt a``; ``q_next = integrate(q, dt v_next)``.
    """
    pinocchio.crba(pm, pd, q)
    M = pd.M
    M = np.triu(M) + np.triu(M, 1).T
    nle = pinocchio.nonLinearEffects(pm, pd, q, v)
    a = np.linalg.solve(M, tau - nle)
    v_next = v + dt * a
    q_next = pinocchio.integrate(pm, q, dt * v_next)
    return q_next, v_next


def time_pinocchio_step(model, *, n_steps: int = 20000, root="left_foot", seed: int = 0) -> float:
    """Microseconds per :func:`pinocchio_step` (Python-driven), mean over ``n_steps``.

    Starts from a small seeded random state and applies only the joint damping
    ``tau = -D v`` (the robot falls; the cost per step does not depend on the state).
    """
    pm, pd, idx = build_pinocchio(model, root)
    tree = model.tree(_parse_root(root, "toe"))
    rng = np.random.default_rng(seed)
    q = to_pin(idx, rng.normal(0.0, 0.05, pm.nq))
    v = to_pin(idx, rng.normal(0.0, 0.1, pm.nv))
    D = to_pin(idx, tree.damping)
    dt = model.config.sampling_time_s
    for _ in range(min(200, n_steps)):          # warm-up
        q, v = pinocchio_step(pm, pd, q, v, -D * v, dt)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        q, v = pinocchio_step(pm, pd, q, v, -D * v, dt)
    t1 = time.perf_counter()
    return (t1 - t0) / n_steps * 1e6
