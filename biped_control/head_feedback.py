"""What the controller knows of its head and support foot when vision is a camera.

With ``--vision camera`` the controller no longer reads the true state's world position.
It forms psi (Eq. 16) from

* the **head estimate** of the vision node (world position of the psi point, stamped with
  its image time), and
* what the robot itself knows: the joint encoders (the 16 anatomical angles), the support
  foot's pivot angle q1 (a foot IMU), the contact state (foot switches: support side,
  pivot, free foot in the air or not), and
* a **dead-reckoned support point** ``W_est``: the world position of the support foot's
  pivot.  It starts at the true one (the robot is placed at a known spot: the world frame is
  its initial stance; after t = 0 it takes no position from ground truth), and at every
  change of support point (exchange, or the flat foot rocking onto its other sole point) it
  moves by the kinematic vector from the old to the new point (encoders, at the first state
  after the change).  The slip of a support foot (y1) is not measured: the controller's
  coordinates have y1 = 0, so a slip shows up only through the head estimate.

psi's reference (the floor point ahead of the support foot, and its slide after an exchange)
is built from ``W_est`` exactly as the ideal controller builds it from the true state.  The
head point used at a control instant (:attr:`vmode`, :attr:`vc` for
:func:`biped_control.compiled.combined_torque_est_k`):

* ``hold``: the newest estimate's position, held between frames and over lost frames;
* ``predict``: the newest estimate carried forward by the encoders: ``W_est + FK(q(t)) +
  c`` with ``c = head_estimate(t_c) - (W_est + FK(q(t_c)))`` fixed at each new estimate (t_c
  its image time); a lost frame keeps the last ``c``.

Before the first estimate arrives both use the kinematic head point (``c = 0``).
"""

from __future__ import annotations

import numpy as np

from .errors import ControlError

#: Kinematic head points kept for the predict policy [ns] (longer than any latency used).
HISTORY_NS = 2_000_000_000


class HeadFeedback:
    """The controller's head/support estimate (see the module doc).  ``policy``: hold |
    predict; ``W_support0`` (3,) [m]: the support point's world position at t = 0."""

    def __init__(self, *, policy: str, W_support0):
        if policy not in ("hold", "predict"):
            raise ControlError(f"vision policy must be hold or predict, got {policy!r}")
        self.policy = policy
        self.W_est = np.array(W_support0, dtype=np.float64)
        self.vc = np.zeros(3)
        self.have_estimate = False
        self.estimates = 0
        self._K: dict[int, np.ndarray] = {}

    @property
    def vmode(self) -> int:
        """1: the head point is ``vc``; 2: the kinematic head point plus ``vc``."""
        return 1 if (self.policy == "hold" and self.have_estimate) else 2

    def record_kinematic_head(self, t_ns: int, W_p_head_kin) -> None:
        """The kinematic head point ``W_est + FK(q)`` [m] of the command at ``t_ns`` (predict
        needs it at image times)."""
        if self.policy != "predict":
            return
        self._K[int(t_ns)] = np.array(W_p_head_kin, dtype=np.float64)
        if len(self._K) > 4096:
            cut = int(t_ns) - HISTORY_NS
            for k in [k for k in self._K if k < cut]:
                del self._K[k]

    def on_estimate(self, t_image_ns: int, W_p_head) -> None:
        """A new (not lost) head estimate of the image taken at ``t_image_ns``."""
        W_p_head = np.asarray(W_p_head, dtype=np.float64)
        if self.policy == "hold":
            self.vc = W_p_head.copy()
        else:
            K = self._K.get(int(t_image_ns))
            if K is None:
                raise ControlError(f"no kinematic head point recorded at the image time "
                                   f"{int(t_image_ns)} ns (predict policy)")
            self.vc = W_p_head - K
        self.have_estimate = True
        self.estimates += 1

    def on_support_change(self, shift) -> None:
        """The support point moved to another sole point: ``shift`` (3,) [m] is the
        kinematic vector from the old point to the new one."""
        self.W_est = self.W_est + np.asarray(shift, dtype=np.float64)
