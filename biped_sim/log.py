"""The closed-loop log: one row per sampling period, at the start of the period (``LOG_NAMES``).

The schema and the compiled writer of a row (:func:`log_step`) are shared by every producer
of the log: the in-process loop (``biped_control.loop``), the plant node, and the bag replay
that rebuilds the log from the recorded messages (``vla_biped.analysis.replay``).  Times [ns],
angles [rad], heights and positions [m] (world frame), powers [W].
"""

from __future__ import annotations

import numba as nb

from . import contact as C
from .kernel import _JIT

# log columns (one row per sampling period, at the start of the period)
(L_T, L_Q8, L_QD8, L_HEADZ, L_WAISTZ, L_PIN, L_PABS, L_PPOS, L_MODE, L_SIDE, L_PELVY, L_HEADY, L_PIVTOE,
 L_ROOT) = range(14)
L_Q = L_ROOT + 3          # the tree coordinates q[0..17] (for stick figures and replay)
L_LEN = L_Q + 18
LOG_NAMES = ("t", "q8", "q8_dot", "head_z", "waist_z", "power", "power_abs", "power_pos", "mode", "support_right",
             "pelvis_y", "head_y", "pivot_toe", "root_x", "root_y", "root_z") + tuple(f"q{i}" for i in range(18))
SUPPORT_CONTACT = ("flat", "toe", "heel")
FREE_CONTACT = ("air", "toe", "heel", "flat")


@nb.njit(**_JIT)
def mode_code(mode, pivot_is_toe):
    sc = 0 if mode[C.M_Q1] == 0 else (1 if pivot_is_toe else 2)
    ss = mode[C.M_Y1]
    ct, ch = mode[C.M_CT], mode[C.M_CH]
    fc = 3 if (ct == 1 and ch == 1) else (1 if ct == 1 else (2 if ch == 1 else 0))
    fsl = 1 if (fc > 0 and mode[C.M_FT] == C.SLIP) else 0
    return sc + 3 * ss + 6 * fc + 24 * fsl


def mode_name(code: int) -> str:
    code = int(code)
    sc, ss, fc, fsl = code % 3, (code // 3) % 2, (code // 6) % 4, code // 24
    sup = f"{SUPPORT_CONTACT[sc]}-{'slip' if ss else 'stick'}"
    free = "air" if fc == 0 else f"{FREE_CONTACT[fc]}-{'slip' if fsl else 'stick'}"
    return f"{sup}/{free}"


@nb.njit(**_JIT)
def log_step(kt, geo, q, qd, tau, mode, W_p_root, head_body, head_off, support_right, t_ns, WR, Wp, log, log_n):
    """Append one log row (LOG_NAMES) for the state at the start of a period under ``tau``.
    WR, Wp must hold the world frames of ``q`` (as after the controller)."""
    n = q.shape[0]
    i = log_n[0]
    if i >= log.shape[0]:
        return
    pin = 0.0
    pabs = 0.0
    ppos = 0.0
    for j in range(n):
        pw = tau[j] * qd[j]
        pin += pw
        pabs += abs(pw)
        if pw > 0.0:
            ppos += pw
    log[i, L_T] = t_ns
    log[i, L_Q8] = q[8]
    log[i, L_QD8] = qd[8]
    log[i, L_HEADZ] = C.point_row(WR, Wp, head_body, head_off, 2) + W_p_root[2]
    log[i, L_HEADY] = C.point_row(WR, Wp, head_body, head_off, 1) + W_p_root[1]
    # waist height: the pelvis centre of mass (body 4)
    log[i, L_WAISTZ] = C.point_row(WR, Wp, 4, kt.com[4], 2) + W_p_root[2]
    log[i, L_PELVY] = C.point_row(WR, Wp, 4, kt.com[4], 1) + W_p_root[1]
    log[i, L_PIN] = pin
    log[i, L_PABS] = pabs
    log[i, L_PPOS] = ppos
    log[i, L_MODE] = mode_code(mode, geo.pivot_is_toe)
    log[i, L_SIDE] = 1.0 if support_right else 0.0
    log[i, L_PIVTOE] = 1.0 if geo.pivot_is_toe else 0.0
    for r in range(3):
        log[i, L_ROOT + r] = W_p_root[r]
    for j in range(n):
        log[i, L_Q + j] = q[j]
    log_n[0] = i + 1
