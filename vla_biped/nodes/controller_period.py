"""One command of the controller node as one compiled call (:func:`controller_period`).

With ideal vision (``head_source: state``) a command is a function of the state message
alone: the tree coordinates from ``/joint_states`` (``plant_node.state_coordinates``), the
combined torque of Eq. 24 (``biped_control.compiled.combined_torque_k``, as
``ControllerCore.torque`` calls it) and the command in anatomical order.  Done as three
Python steps, each behind numba's dispatcher or numpy indexing, that was most of the
controller's share of the lockstep's period over DDS; this is the same arithmetic in the
same order, so the commands stay bit for bit what they were.  The first command (the
reference's start) and the camera's head sources stay on ``ControllerCore``.
"""

from __future__ import annotations

import numba as nb
from numba.experimental import structref

from biped_control.compiled import combined_torque_k
from biped_sim.kernel import _JIT, Record, _RecordType, _record


class ControllerArgs(Record):
    """What :func:`controller_period` takes that stays the same while the support stands:
    the tree (``kt``, the index map ``perm``/``sgn``, psi's points ``head_body``,
    ``head_off``, ``ref_off``, ``support_right``), the controller core's arrays (``ctl``,
    ``p``, ``iv``, ``ws``, ``WR``, ``Wp``, ``row``, ``tau``) and the outputs: the tree
    coordinates ``q`` (n,), the root's world position ``W`` (3,) [m] and the command
    ``cmd`` (16,) [N m]."""


@structref.register
class _ControllerArgsType(_RecordType):
    pass


_record(ControllerArgs, _ControllerArgsType,
        "kt perm sgn head_body head_off ref_off support_right ctl p iv ws WR Wp row tau q W cmd")


@nb.njit(cache=True)
def _new_controller_args(*args):
    return ControllerArgs(*args)


ControllerArgs._new = _new_controller_args


@nb.njit(**_JIT)
def controller_period(a, position, t, free_floating):
    """The command ``a.cmd`` (16,) [N m, anatomical order] for the ``/joint_states``
    ``position`` (21,) (16 joints, then the tree ground frame's x, y, z in W [m], slip y1
    [m], pivot q1 [rad]) at ``t`` [s]; ``free_floating``: the free foot has no contact
    (``/gait/mode``).  Leaves the state's coordinates in ``a.q``, ``a.W`` and the tree's
    torque in ``a.tau``, the world frames of ``a.q`` in ``a.WR``, ``a.Wp``."""
    perm, sgn, q, W = a.perm, a.sgn, a.q, a.W
    nj = perm.shape[0]
    for i in range(nj):
        q[perm[i]] = sgn[i] * position[i]
    q[0] = position[nj + 3]
    q[1] = position[nj + 4]
    for r in range(3):
        W[r] = position[nj + r]
    ctl = a.ctl
    combined_torque_k(a.kt, q, W, t, ctl[0], ctl[1:4], a.support_right, free_floating, a.p, a.iv,
                      a.head_body, a.head_off, a.ref_off, a.ws, a.WR, a.Wp, a.row, a.tau)
    tau, cmd = a.tau, a.cmd
    for i in range(nj):
        cmd[i] = sgn[i] * tau[perm[i]]
