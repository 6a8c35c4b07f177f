"""The records of one hybrid step: the state it advances and the scratch it writes.

:func:`biped_sim.contact.advance` takes ``(kt, geo, hs, tau, dt, sc)``: the tree and the
contact geometry (``KTree``, ``Geo``: constant between re-rootings), the hybrid state ``hs``
(advanced in place), the torques and the step length, and the scratch ``sc`` (overwritten;
its outputs read after the call).  ``hs`` is a namedtuple of arrays; ``sc``, like ``KTree``,
``Geo`` and the workspaces ``Work`` and ``CWork`` it holds, is a :class:`biped_sim.kernel.Record`
(a numba structref, passed to a compiled call as one pointer).  A field added here is added for every caller.
All arrays are in the order of the current tree (root = the support foot, see
:mod:`biped_sim.tree`): coordinate 0 is the support's slip y1, 1 its pivot q1.

:class:`Modes` names the slots of a mode array for Python code (the compiled stages read
the ``M_*`` slots directly).
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numba.experimental import structref

from ..kernel import Record, _RecordType, _record, workspace
from .layout import (EVBUF, F_LEN, M_AIRBORNE, M_AP, M_CH, M_CT, M_FS, M_FT, M_HOLD,
                     M_JUSTLEFT, M_PULL, M_Q1, M_SLIPBLOCK, M_SS, M_STOP, M_Y1, SLIP,
                     cworkspace)


class HybridState(NamedTuple):
    """The hybrid state the step advances in place.

    q      (n,) float64  generalised coordinates [m for y1, rad for the others]: y1 the
                         support's slip along the floor (tree ground frame), q1 its pivot
                         angle, then the joints pelvis-outward
    qd     (n,) float64  their rates [m/s, rad/s]
    mode   (MODE_LEN,) int64   the contact mode, slots ``M_*`` (see :mod:`.layout`; named
                         in Python by :class:`Modes`)
    fs     (FS_LEN,) float64   the floor state carried with the mode: ``FS_ANCHOR`` the y [m]
                         of the free foot's stick row in the tree ground frame, ``FS_ROOTZ``
                         the world z [m] of that frame
    books  (B_LEN,) float64    the energy books integrated over the run, slots ``B_*``
                         [J; the pull books s, N s, N]
    """
    q: np.ndarray
    qd: np.ndarray
    mode: np.ndarray
    fs: np.ndarray
    books: np.ndarray


class Scratch(Record):
    """What one step overwrites: work arrays, and the outputs of the last call.

    ws         the dynamics workspace (``kernel.workspace(n)``: joint transforms, mass
               matrix, ...), the joint frames current for the end state after R_DONE
    cw         the contact workspace (``layout.CWork``: world frames, rows, solve, the
               event cache, the scratch rows ``A_*`` of the step)
    free_buf   (n,) int64   the free coordinates of the current mode (``free_set``)
    ev         (EVBUF, 3) float64  the events met in the call: rows (kind ``EV_*``, arg,
               time from the call start [s]); dropped when full
    evn        (1,) int64   their count: the caller sets it to 0 before each call
    forces_out (F_LEN,) float64    the contact forces at the start of the call's last
               interval, slots ``F_*`` [N, W] (ground on the robot)
    """


@structref.register
class _ScratchType(_RecordType):
    pass


_record(Scratch, _ScratchType, "ws cw free_buf ev evn forces_out")


@nb.njit(cache=True)
def _new_scratch(*args):
    return Scratch(*args)


Scratch._new = _new_scratch


def scratch(n: int) -> Scratch:
    """The scratch of an n-coordinate tree."""
    return Scratch(ws=workspace(n), cw=cworkspace(n), free_buf=np.zeros(n, dtype=np.int64),
                   ev=np.zeros((EVBUF, 3)), evn=np.zeros(1, dtype=np.int64), forces_out=np.zeros(F_LEN))


def _slot(i: int, doc: str) -> property:
    def get(self) -> int:
        return int(self.a[i])

    def put(self, v) -> None:
        self.a[i] = v
    return property(get, put, doc=doc)


class Modes:
    """Named reads and writes of a contact-mode array (``HybridState.mode``, the ``M_*``
    slots), for Python code; the array is the record's own, not a copy."""

    __slots__ = ("a",)

    def __init__(self, a: np.ndarray):
        self.a = a

    support_slipping = _slot(M_Y1, "1: the support's y1 is free (the support foot slips)")
    support_point = _slot(M_Q1, "1: the support's q1 is free (it stands on its pivot point only)")
    support_slip_sign = _slot(M_SS, "the sign of y1_dot while the support slips (+1/-1)")
    free_toe = _slot(M_CT, "1: the free foot's toe is in contact")
    free_heel = _slot(M_CH, "1: the free foot's heel is in contact")
    free_tangential = _slot(M_FT, "the free foot's tangential state in contact: STICK or SLIP")
    free_slip_sign = _slot(M_FS, "the free foot's slip sign")
    stick_point = _slot(M_AP, "the free sole point carrying the stick row: 0 toe, 1 heel")
    airborne = _slot(M_AIRBORNE, "1: the free foot cleared the floor since the last exchange")
    just_left = _slot(M_JUSTLEFT, "1: the free foot just left the floor as a lifting support")
    pulled = _slot(M_PULL, "1: the rooted support is being pulled")
    slip_blocked = _slot(M_SLIPBLOCK, "1: the support may not start slipping before time advances")
    held = _slot(M_HOLD, "1: the current mode is held until time advances (a cycle)")

    @property
    def free_contact(self) -> bool:
        """The free foot touches the floor (toe or heel)."""
        return self.free_toe == 1 or self.free_heel == 1

    @property
    def free_slips(self) -> bool:
        """The free foot touches the floor and slips."""
        return self.free_contact and self.free_tangential == SLIP

    def stop(self, k: int) -> int:
        """1: joint stop k is active."""
        return int(self.a[M_STOP + k])

    def set_stop(self, k: int, active) -> None:
        self.a[M_STOP + k] = active
