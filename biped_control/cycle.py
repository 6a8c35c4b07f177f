"""The walking cycle's Poincare section and its transient, shared by the bag analysis and the
in-process loop.

The section is the state at each support exchange, before re-rooting, in the tree
coordinates of the old support tree (``SECTION``: the waist q8 and its rate, the stance
and swing hip angles q4, q5 and their rates).  :mod:`vla_biped.analysis.report` builds it
from a bag's ``/gait/exchange_state``; :class:`biped_control.loop.ClosedLoop` keeps the same
states in memory (``exchange_states``), so that a search or a sweep can ask whether a walk
settled onto its cycle by the very criterion ``biped analyze`` applies to the bag
(:func:`section_transient`), without recording one.

Log conventions: ``log`` has one row per sampling period (columns of
:data:`biped_sim.log.LOG_NAMES`), ``qlog`` every ``QLOG_EVERY``-th row of it with the tree
coordinates (what a bag keeps of them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from biped_sim.log import L_PIVTOE, L_Q, L_Q8, L_QD8, L_SIDE, L_T

from .floquet import Settling, settled_from

#: section coordinates: (name, tree index, rate?)
SECTION = (('waist', 8, False), ('waist_dot', 8, True), ('stance_hip', 4, False), ('swing_hip', 5, False),
           ('stance_hip_dot', 4, True), ('swing_hip_dot', 5, True))
SECTION_NAMES = tuple(n for n, _i, _r in SECTION)
SECTION_UNITS = ('rad', 'rad/s', 'rad', 'rad', 'rad/s', 'rad/s')
#: the transient criterion: within this fraction of each coordinate's cycle size
TRANSIENT_TOL = 0.1
#: the linear regime the return map is fitted from
LINEAR_TOL = 0.5
#: section states of each supporting side the criterion needs at least
MIN_TAIL = 4
RANK_TOL = 1e-8
#: periods between rows of the tree-coordinate log a bag keeps (stick figures)
QLOG_EVERY = 50


@dataclass(frozen=True)
class ExchangeSample:
    """The state at a support exchange, before re-rooting: time [ns], the old support side
    ('left' or 'right'), tree coordinates q and rates qd (18,) of the old support tree."""
    t_ns: int
    side: str
    q: np.ndarray
    qd: np.ndarray


def section_of(exchanges: Sequence[ExchangeSample]):
    """(exchange times [ns] (K,), section states X (K, len(SECTION)), old support sides (K,)).
    Any records with ``t_ns``, ``side``, ``q``, ``qd`` serve (a bag's ``ExchangeState`` too)."""
    t = np.array([x.t_ns for x in exchanges], dtype=np.int64)
    X = np.array([[(x.qd if rate else x.q)[i] for _n, i, rate in SECTION] for x in exchanges],
                 dtype=float).reshape(len(exchanges), len(SECTION))
    return t, X, [x.side for x in exchanges]


def cycle_size_of(*, log: np.ndarray, qlog: np.ndarray, dt_ns: int, X: np.ndarray):
    """Each section coordinate's cycle size: its RMS swing about its mean over the recorded
    motion (q8 and q8_dot from every period of ``log``; q4, q5 from the tree-coordinate log
    ``qlog``, their rates from the differences of its consecutive rows within one support
    tree).  Where the record gives no swing, the section states' own spread (else 1).
    Returns (scale (len(SECTION),), {coordinate: where it came from})."""
    scale = np.zeros(len(SECTION))
    src = {}
    for j, (n, i, rate) in enumerate(SECTION):
        v = None
        if i == 8 and len(log) > 2:
            v = log[:, L_QD8 if rate else L_Q8]
            where = 'log (every period)'
        elif len(qlog) > 2:
            q = qlog[:, L_Q + i]
            if not rate:
                v, where = q, 'tree-coordinate log'
            else:
                dt = np.diff(qlog[:, L_T]) * 1e-9
                same = ((np.diff(qlog[:, L_SIDE]) == 0) & (np.diff(qlog[:, L_PIVTOE]) == 0)
                        & (np.abs(dt - QLOG_EVERY * dt_ns * 1e-9) < 0.5 * dt_ns * 1e-9))
                if np.sum(same) > 2:
                    v, where = (np.diff(q) / np.where(dt > 0, dt, 1.0))[same], 'differences of the tree-coordinate log'
        sd = float(np.std(v)) if v is not None else 0.0
        if not (sd > 0 and math.isfinite(sd)):
            sd = float(np.std(X[:, j])) if len(X) else 0.0
            where = "the section states' own spread (the record gives no swing)"
            if not sd > 0:
                sd, where = 1.0, 'no swing recorded: 1'
        scale[j] = sd
        src[n] = where
    return scale, src


@dataclass(frozen=True)
class SectionTransient:
    """Whether a walk settled onto its cycle by the section criterion of ``biped analyze``:
    ``steps`` (the transient in exchanges) and ``time_s`` (when the cycle was entered), None
    if it never settled; ``settling`` the criterion's full answer (the failing coordinate and
    by how much it strays, in units of its cycle size)."""
    steps: Optional[int]
    time_s: Optional[float]
    settling: Settling


def section_transient(*, exchanges: Sequence[ExchangeSample], log: np.ndarray, dt_ns: int,
                      qlog: Optional[np.ndarray] = None) -> SectionTransient:
    """The transient of the walking cycle by the section criterion (``TRANSIENT_TOL`` of each
    coordinate's cycle size, at least ``MIN_TAIL`` states of each side; the module doc of
    :mod:`vla_biped.analysis.report`).  ``log``: every period (L_LEN columns); ``qlog``:
    the tree-coordinate rows the bag keeps (default: every ``QLOG_EVERY``-th row of ``log``)."""
    t, X, sides = section_of(exchanges)
    if qlog is None:
        qlog = log[::QLOG_EVERY]
    counts = {s: sides.count(s) for s in ('left', 'right')}
    if min(counts.values()) < MIN_TAIL:
        st = Settling(step=None, tol=TRANSIENT_TOL,
                      message=f"{counts['left']} left- and {counts['right']} right-support exchange(s): fewer "
                              f"than {MIN_TAIL} of each side")
        return SectionTransient(steps=None, time_s=None, settling=st)
    scale, _src = cycle_size_of(log=log, qlog=qlog, dt_ns=dt_ns, X=X)
    st = settled_from(X, scale=scale, groups=sides, tol=TRANSIENT_TOL, min_tail=MIN_TAIL, names=SECTION_NAMES,
                      units=SECTION_UNITS)
    if st.step is None:
        return SectionTransient(steps=None, time_s=None, settling=st)
    return SectionTransient(steps=int(st.step), time_s=float(t[st.step] * 1e-9), settling=st)


__all__ = ["SECTION", "SECTION_NAMES", "SECTION_UNITS", "TRANSIENT_TOL", "LINEAR_TOL", "MIN_TAIL", "RANK_TOL",
           "QLOG_EVERY", "ExchangeSample", "section_of", "cycle_size_of", "SectionTransient", "section_transient"]
