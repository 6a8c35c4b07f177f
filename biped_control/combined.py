"""The combined controller of Eq. 24: tau = tau_h + tau_t + tau_w."""

from __future__ import annotations

import numpy as np

from biped_sim.tree import KinematicTree

from .feedforward import feedforward_torque
from .params import ControlParams
from .visual_lifting import Reference, visual_lifting_torque


def combined_torque(tree: KinematicTree, *, q, W_p_root, t: float, ref: Reference, free_floating: bool,
                    params: ControlParams, W_p_head=None, W_R_head=None) -> np.ndarray:
    """tau (n,) [N m] of Eq. 24 in the tree's coordinate order; tau[0] = tau[1] = 0."""
    tau = visual_lifting_torque(tree, q=q, W_p_root=W_p_root, t=t, ref=ref, params=params,
                                W_p_head=W_p_head, W_R_head=W_R_head)
    tau += feedforward_torque(t=t, t2=ref.t2, q7=float(q[7]), free_floating=free_floating,
                              support_side=tree.root.side, params=params, n=tree.n)
    tau[0] = tau[1] = 0.0
    return tau
