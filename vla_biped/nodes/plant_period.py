"""One sampling period of the plant node as one compiled call (:func:`plant_period`).

The plant node's period was a chain of Python calls, each a compiled kernel behind numba's
dispatcher: the held command mapped to the tree's torque, the world frames of the state, its
log row (:func:`biped_sim.log.log_step`), the hybrid step (:func:`biped_sim.contact.advance`),
then the ``/joint_states`` fields of the new state by numpy indexing.  Over DDS that Python is
on the lockstep's critical path twice per period (plant and controller), in processes whose
caches the other nodes have just used, and it cost the plant about as much as the step
itself.  :func:`period` does the same arithmetic in the same order, so the run, its log
and its bag stay bit for bit what they were; what the plant must decide in Python (events,
an exchange, a fall: :meth:`biped_sim.plant.Plant.finish_advance`) is left to it.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from biped_sim import contact as C
from biped_sim.kernel import _JIT, Record, _RecordType, _joint_transforms, _record
from biped_sim.log import log_step
from vla_biped.ros.cdr import js_layout

from . import topics as T
from .wire import joint_state_cdr


class PeriodArgs(Record):
    """What :func:`plant_period` takes that stays the same while the support stands (one
    record: a compiled call's dispatch costs per argument, and 20 of them cost about what
    the step does).  The plant node makes one per support tree and state records
    (``PlantNode._period_args``); the arguments are those of :func:`period`."""


@structref.register
class _PeriodArgsType(_RecordType):
    pass


_record(PeriodArgs, _PeriodArgsType,
        "kt geo hs sc perm sgn tau ws WR Wp head_body head_off support_right W_p_root log log_n dt fields "
        "dt_ns cdr cdr_off stamp mode0")

#: :func:`quiet_period`'s code for a command with a non-finite effort (nothing was done)
Q_BAD = -1000


@nb.njit(cache=True)
def _new_period_args(*args):
    return PeriodArgs(*args)


PeriodArgs._new = _new_period_args


def period_args(plant, info, *, ws, WR, Wp, log, log_n, fields) -> PeriodArgs:
    """The :class:`PeriodArgs` of ``plant`` (a ``biped_sim.plant.Plant``) as it stands: its
    tree, records and root position, the tree's index map ``info``
    (``plant_node.TreeInfo``), the caller's kinematics workspace ``ws`` and frames ``WR``,
    ``Wp``, log ``log``/``log_n`` and ``/joint_states`` fields ``fields`` (3, 21); a torque
    buffer of its own, and the ``/joint_states`` CDR of the tree's frame that
    :func:`quiet_period` fills (``cdr``: the bytes, ``cdr_off``: the offsets of the stamp and
    of the position, velocity and effort data)."""
    rec = plant.kernel_buffers()
    frame = T.frame_of(plant.root.side, plant.root.pivot)
    zeros = np.zeros(fields.shape[1])
    cdr = np.frombuffer(joint_state_cdr(0, frame, T.STATE_JOINT_NAMES, zeros, zeros, zeros),
                        dtype=np.uint8).copy()
    _, arrays, _ = js_layout(cdr.tobytes())
    off = np.array([4] + [d for _, d, _ in arrays], dtype=np.int64)
    return PeriodArgs(kt=plant.kt, geo=plant.geo, hs=rec.hs, sc=rec.sc, perm=info.perm, sgn=info.sgn,
                      tau=np.zeros(plant.tree.n), ws=ws, WR=WR, Wp=Wp, head_body=np.int64(info.head_body),
                      head_off=info.head_off, support_right=plant.root.side == 'right',
                      W_p_root=plant.W_p_root, log=log, log_n=log_n, dt=plant.dt_ns * 1e-9,
                      fields=fields, dt_ns=np.int64(plant.dt_ns), cdr=cdr, cdr_off=off,
                      stamp=np.zeros(1, dtype=np.int64), mode0=np.zeros_like(rec.hs.mode))


@nb.njit(**_JIT)
def plant_period(a, cmd, t_ns):
    """:func:`period` with the arguments of the :class:`PeriodArgs` ``a``."""
    return period(a.kt, a.geo, a.hs, a.sc, cmd, a.perm, a.sgn, a.tau, a.ws, a.WR, a.Wp, a.head_body,
                  a.head_off, a.support_right, t_ns, a.W_p_root, a.log, a.log_n, a.dt, a.fields)


@nb.njit(**_JIT)
def quiet_period(a, cmd, t_ns):
    """The plant node's period on its fast path (rclpy): :func:`plant_period`, after a check
    of the command ``cmd`` (16,) -- an effort not finite returns ``(Q_BAD, 0.0, False)``
    with nothing done (the node's general path reports it) -- and then whether the period
    was quiet: integrated whole (``C.R_DONE``), no event, the contact mode array unchanged.
    A quiet period leaves the new state's ``/joint_states`` CDR in ``a.cdr`` (stamped
    ``t_ns + a.dt_ns``: the bytes ``wire.joint_state_cdr`` makes of ``a.fields``).

    Returns ``(code, used, quiet)``."""
    for i in range(cmd.shape[0]):
        if not np.isfinite(cmd[i]):
            return Q_BAD, 0.0, False
    mode, mode0 = a.hs.mode, a.mode0
    for i in range(mode.shape[0]):
        mode0[i] = mode[i]
    code, used = plant_period(a, cmd, t_ns)
    if code != C.R_DONE or a.sc.evn[0] != 0:
        return code, used, False
    for i in range(mode.shape[0]):
        if mode[i] != mode0[i]:
            return code, used, False
    state_cdr(a.cdr, a.cdr_off, a.fields, t_ns + a.dt_ns, a.stamp)
    return code, used, True


@nb.njit(**_JIT)
def state_cdr(cdr, off, fields, t_ns, stamp):
    """Write the stamp ``t_ns`` [ns] and the rows of ``fields`` (3, m) into the CDR
    JointState ``cdr`` (uint8) at ``off`` (stamp, position, velocity, effort offsets);
    ``stamp`` (1,) int64 scratch."""
    sec = t_ns // 1_000_000_000
    # little endian: the int32 sec, then the uint32 nanosec
    stamp[0] = sec | ((t_ns - sec * 1_000_000_000) << 32)
    s8 = stamp.view(np.uint8)
    for b in range(8):
        cdr[off[0] + b] = s8[b]
    for r in range(3):
        f8 = fields[r].view(np.uint8)
        o = off[r + 1]
        for b in range(f8.shape[0]):
            cdr[o + b] = f8[b]


@nb.njit(**_JIT)
def period(kt, geo, hs, sc, cmd, perm, sgn, tau, ws, WR, Wp, head_body, head_off,
           support_right, t_ns, W_p_root, log, log_n, dt, fields):
    """The first hybrid advance of one period of the plant node, in place.

    ``cmd`` (16,) [N m]: the held command in anatomical order (``topics.JOINT_NAMES``);
    ``perm``, ``sgn`` (16,): the tree's index map (``plant_node.TreeInfo``: tree coordinate
    perm[i], torque sgn[i] * cmd[i]); ``tau`` (n,): written, the generalised torque of the
    period (0 on the passive slip and pivot joints); ``ws``, ``WR`` (n, 3, 3), ``Wp``
    (n, 3): the node's kinematics workspace and the world frames (root at the origin) of
    the state at the period's start, written; one log row appended to ``log`` at
    ``log_n``; ``hs``, ``sc``: the plant's hybrid state and scratch
    (``Plant.kernel_buffers``), advanced by up to ``dt`` [s] as ``Plant.step`` does.

    Returns ``(code, used)`` of :func:`biped_sim.contact.advance`.  Where the whole period
    was integrated (``C.R_DONE``), ``fields`` (3, 21) holds the ``/joint_states`` position,
    velocity and effort of the state reached, as ``PlantNode._state_fields`` computes them
    (16 anatomical joints, then the tree ground frame's x, y, z in W [m], slip y1 [m] and
    pivot q1 [rad]; the effort is ``cmd``); valid while the tree stays the same.
    """
    n = tau.shape[0]
    nj = perm.shape[0]
    for j in range(n):
        tau[j] = 0.0
    for i in range(nj):
        tau[perm[i]] = sgn[i] * cmd[i]
    q, qd = hs.q, hs.qd
    _joint_transforms(kt, q, ws.R, ws.ph)
    C.world_frames(kt, ws, WR, Wp)
    log_step(kt, geo, q, qd, tau, hs.mode, W_p_root, head_body, head_off, support_right, t_ns, WR, Wp,
             log, log_n)
    sc.evn[0] = 0
    code, used = C.advance(kt, geo, hs, tau, dt, sc)
    if code == C.R_DONE:
        pos, vel, eff = fields[0], fields[1], fields[2]
        for i in range(nj):
            pos[i] = sgn[i] * q[perm[i]]
            vel[i] = sgn[i] * qd[perm[i]]
            eff[i] = cmd[i]
        for r in range(3):
            pos[nj + r] = W_p_root[r]
            vel[nj + r] = 0.0
            eff[nj + r] = 0.0
        pos[nj + 3] = q[0]
        pos[nj + 4] = q[1]
        vel[nj + 3] = qd[0]
        vel[nj + 4] = qd[1]
        eff[nj + 3] = 0.0
        eff[nj + 4] = 0.0
    return code, used
