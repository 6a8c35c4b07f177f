"""The controller core: what the in-process loop and the controller node share, by construction.

Between sampling periods the combined controller (Eq. 24, :mod:`biped_control.compiled`)
carries psi's reference slide (``ctl`` = [t2 [s], W_start (3) [m]]: the reference slides
from W_start to the new support's point from the exchange time t2 on) and, with camera
vision, the head/support estimate (:class:`~biped_control.head_feedback.HeadFeedback`).
:class:`ControllerCore` owns both and every rule that changes them:

* the start: the first reference is the support foot's own point (t2 = 0, no slide);
* a support exchange: the slide restarts from the reference of the pre-exchange state at
  the period in progress (:meth:`ControllerCore.on_exchange`);
* a change of support point with camera vision: the dead-reckoned support point moves by
  the encoders (:meth:`ControllerCore.on_support_change`);
* the controller's coordinates: the true state, or with camera vision the state without
  the slip y1 and with the dead-reckoned support point (:meth:`ControllerCore.coordinates`);
* one period's torque (:meth:`ControllerCore.torque`).

``biped_control.loop.ClosedLoop`` hands the same arrays (``ctl``, ``p``, ``iv``, ``vmode``,
``vW``, ``vc``, ``qc``) to its compiled inner loop; the controller node calls the methods
with the state it rebuilt from the topics.  Positions [m] in the world frame, times [ns]
unless named [s].
"""

from __future__ import annotations

import numpy as np

from biped_sim import kernel as K
from biped_sim.contact import world_frames
from biped_sim.tree import Root

from .compiled import (I_REF, P_OFF, ROW_EXTRA, combined_torque_est_k, combined_torque_k, pack_params, reference_k,
                       root_change_shift, support_reference_k)
from .head_feedback import HeadFeedback
from .params import ControlParams


class ControllerCore:
    """The combined controller's state and rules (see the module doc) for trees of ``n``
    coordinates; ``feedback``: camera vision's head/support estimate, None for ideal vision."""

    def __init__(self, params: ControlParams, *, n: int, feedback: HeadFeedback | None = None):
        self.params = params
        self.p, self.iv = pack_params(params)
        self.ctl = np.zeros(4)
        self.feedback = feedback
        self.ws = K.workspace(n)
        self.WR = np.zeros((n, 3, 3))
        self.Wp = np.zeros((n, 3))
        self.row = np.zeros(n + ROW_EXTRA)
        self.tau = np.zeros(n)
        self.qc = np.zeros(n)
        self.head_kin = np.zeros(3)
        self.vW = np.zeros(3)
        self.vc = np.zeros(3)
        self.vmode = np.int64(0)
        if feedback is not None:
            self.sync_feedback()

    @staticmethod
    def initial_feedback(*, policy: str, q: np.ndarray, W_p_root: np.ndarray) -> HeadFeedback:
        """The camera feedback of a robot whose initial stance (q, W_p_root) is known: the
        world frame is defined by it, so the support point starts at the true one."""
        return HeadFeedback(policy=policy, W_support0=np.asarray(W_p_root) + np.array([0.0, q[0], 0.0]))

    def sync_feedback(self) -> None:
        """Copy the feedback's estimate into the arrays the compiled loop reads."""
        fb = self.feedback
        self.vW[:] = fb.W_est
        self.vc[:] = fb.vc
        self.vmode = np.int64(fb.vmode)

    def coordinates(self, q: np.ndarray, W_p_root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, W_p_root) as the controller sees them: the true state, or with camera vision the
        coordinates without the slip (in ``qc``) and the dead-reckoned support point."""
        if self.feedback is None:
            return q, W_p_root
        self.qc[:] = q
        self.qc[0] = 0.0
        return self.qc, self.feedback.W_est

    def reference_now(self, kt, q, W_p_root, *, t_ns: int, ref_off, sliding: bool = True) -> np.ndarray:
        """psi's reference (3,) at ``t_ns`` for the controller coordinates (q, W_p_root) of the
        tree ``kt``: the sliding one, or (``sliding=False``) the support foot's own point."""
        K._joint_transforms(kt, q, self.ws.R, self.ws.ph)
        world_frames(kt, self.ws, self.WR, self.Wp)
        out = np.zeros(3)
        if sliding:
            reference_k(q, W_p_root, t_ns * 1e-9, self.ctl[0], self.ctl[1:4].copy(), self.p, self.iv, ref_off,
                        self.WR, self.Wp, out)
        else:
            support_reference_k(q, W_p_root, self.iv[I_REF], ref_off, self.p[P_OFF], self.WR, self.Wp, out)
        return out

    def start(self, kt, q, W_p_root, *, ref_off) -> None:
        """The first reference: the support foot's point of the initial (true) state, no slide."""
        qc, W = self.coordinates(q, W_p_root)
        self.ctl[0] = 0.0
        self.ctl[1:4] = self.reference_now(kt, qc, W, t_ns=0, ref_off=ref_off, sliding=False)

    def on_exchange(self, kt, q, W_p_root, *, t_ns: int, t_exchange_ns: int, ref_off) -> None:
        """A support exchange at ``t_exchange_ns`` from the pre-exchange (true) state of the
        old tree ``kt``: psi's reference slides from where it is at the period in progress
        (``t_ns``, the old support's ``ref_off``) to the new support."""
        qc, W = self.coordinates(q, W_p_root)
        self.ctl[1:4] = self.reference_now(kt, qc, W, t_ns=t_ns, ref_off=ref_off)
        self.ctl[0] = t_exchange_ns * 1e-9

    def on_support_change(self, *, tree, kt, q, old_root: Root) -> None:
        """Camera vision, at the first state after a change of support point (exchange or
        repivot) from ``old_root``: the dead-reckoned support point moves by the encoders."""
        if self.feedback is None:
            return
        qc, _ = self.coordinates(q, self.feedback.W_est)
        self.feedback.on_support_change(root_change_shift(tree=tree, kt=kt, q=qc, old_root=old_root, ws=self.ws,
                                                          WR=self.WR, Wp=self.Wp))
        self.sync_feedback()

    def torque(self, kt, q, W_p_root, *, t_ns: int, support_right: bool, free_floating: bool, head_body,
               head_off, ref_off, record_head: bool = True) -> np.ndarray:
        """The torque (n,) [N m] of the period at ``t_ns`` for the true state (q, W_p_root):
        ideal vision takes the true head point, camera vision the estimate (and, with
        ``record_head``, keeps the kinematic head point for the predict policy).  Leaves the
        world frames of the controller coordinates in ``WR``, ``Wp``."""
        t = t_ns * 1e-9
        hb = np.int64(head_body)
        if self.feedback is None:
            combined_torque_k(kt, q, W_p_root, t, self.ctl[0], self.ctl[1:4], support_right, free_floating, self.p,
                              self.iv, hb, head_off, ref_off, self.ws, self.WR, self.Wp, self.row, self.tau)
            return self.tau
        self.sync_feedback()
        qc, W = self.coordinates(q, W_p_root)
        combined_torque_est_k(kt, qc, W, self.vmode, self.vc, t, self.ctl[0], self.ctl[1:4], support_right,
                              free_floating, self.p, self.iv, hb, head_off, ref_off, self.ws, self.WR, self.Wp,
                              self.row, self.tau, self.head_kin)
        if record_head:
            self.feedback.record_kinematic_head(t_ns, self.head_kin)
        return self.tau


__all__ = ["ControllerCore"]
