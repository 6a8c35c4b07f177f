"""The layout of the hybrid state and of the contact scratch, and its small accessors.

Every array the contact stages pass between them is a flat int64/float64 array whose slots
are named here (numba freezes these module-level integers into the compiled kernels, so
this file's text is part of the numba cache key of :mod:`biped_sim`).

Mode array (int64, ``MODE_LEN``):

=====  ====================================================================
index  meaning
=====  ====================================================================
0      support y1 free (support foot slipping)
1      support q1 free (point contact: tiptoe on the toe, or on the heel)
2      support slip sign s (+1/-1: sign of y1_dot while slipping)
3, 4   free-foot toe, heel in contact (0/1)
5      free-foot tangential state: 1 stick, 2 slip (while in contact)
6      free-foot slip sign
7      free-foot point carrying the stick (tangential) row: 0 toe, 1 heel
8      free foot fully airborne since the last support exchange (0/1)
9      free foot just left the floor as a lifting support (0/1): it is not put back
       on the floor by the resting check (only by a touchdown impact) until it rises
       above the clearance; this breaks the support ping-pong of a double support
10     the rooted support is being pulled (its normal force < 0, held: Geo.rooted)
11     the support may not start slipping before time advances: a slip started at this
       instant made it pull (the slipping mode is inconsistent, so it sticks)
12     hold: the force-decided transitions came back to a mode already visited at this
       instant (a cycle: no mode is consistent, as in the Painleve case); the current mode
       is held until time advances, and ``inconsistent_contact`` is recorded
13..   joint stop k active (0/1)
=====  ====================================================================
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from ..kernel import _JIT, Record, _RecordType, _record

AIR, STICK, SLIP = 0, 1, 2
(M_Y1, M_Q1, M_SS, M_CT, M_CH, M_FT, M_FS, M_AP, M_AIRBORNE, M_JUSTLEFT, M_PULL, M_SLIPBLOCK, M_HOLD,
 M_STOP) = range(14)
MAX_VISITED = 24    # modes remembered at one instant (cycle detection)
MAX_STOPS = 16
MODE_LEN = M_STOP + MAX_STOPS
MAX_ROWS = 4 + MAX_STOPS

# forces/powers array (float64, F_LEN)
F_NSUP, F_FSUP, F_TAU1, F_NHEEL, F_NTOE = 0, 1, 2, 3, 4
F_LN = 5            # 5, 6: free toe/heel normal force [N]
F_LT = 7            # 7, 8: free toe/heel tangential force [N]
F_PFRIC = 9         # friction power (<= 0) [W]
F_PCON = 10         # power of the constraint forces along their rows (drift; ~0) [W]
F_PSTOP = 11        # power of the stop forces [W]
F_SLIPC = 12        # the slipping support's normal-force coefficient (see stage(); 1 without slip)
F_FSLIPC = 13       # the same for the slipping free foot: least over its normal rows (1 without slip)
F_STOP = 14         # 14.. stop forces
F_LEN = F_STOP + MAX_STOPS

# books (float64, B_LEN): integrated over the run.  B_PULL*: the rooted support's pull
# (time [s], impulse [N s] of -N_sup while N_sup < 0, most negative N_sup [N]), each
# interval between events taken with its start force (intervals are <= one period)
B_INPUT, B_VISC, B_FRIC, B_CON, B_STOP, B_IMPACT, B_STOPIMP, B_PULLT, B_PULLI, B_PULLMIN = range(10)
B_LEN = 10
N_POWERS = 5        # the books B_INPUT..B_STOP are integrals of the stage powers (integrate._stage_powers)

# fs: float state carried with the mode: [anchor y of the stick row (tree ground frame) [m],
#     world z of the tree's ground frame [m]]
FS_ANCHOR, FS_ROOTZ = 0, 1
FS_LEN = 2

# the kinds of a constraint row (cw.rows_kind): a free sole point's normal (z) row, the free
# foot's stick (y) row, a coordinate locked by an impact, joint stop k at ROW_STOP + k
ROW_LOCK, ROW_NORMAL, ROW_TANGENT, ROW_STOP = -1, 0, 1, 2

# impact() arguments: the sole point that lands (0 toe, 1 heel), the support coordinate
# being locked (0 y1, 1 q1), the stop being hit, each or none; and how the free foot's
# tangential impulse is chosen: as its mode says (TANG_MODE), tried sticking with the
# cone check (TANG_TRY_STICK), or sticking without it (TANG_FORCE_STICK: at a slip reversal)
NO_POINT, NO_LOCK, NO_STOP = -1, -1, -1
LOCK_Y1, LOCK_Q1 = 0, 1
TANG_MODE, TANG_TRY_STICK, TANG_FORCE_STICK = 0, 1, 2

# event kinds recorded in the event buffer
EV_TOUCHDOWN, EV_LIFTOFF, EV_FREE_SLIP, EV_FREE_STICK, EV_SUP_POINT, EV_SUP_FLAT = 1, 2, 3, 4, 5, 6
EV_SUP_SLIP, EV_SUP_STICK, EV_STOP_HIT, EV_STOP_RELEASE, EV_INCONSISTENT = 7, 8, 9, 10, 11
EV_SUP_PULL, EV_SUP_PRESS = 12, 13
#: what an inconsistent_contact event's argument says
INCONSISTENT_DETAIL = ("no consistent free-foot mode: held", "transition cycle at one instant: held",
                       "support slip blew up: stuck", "ill-posed support slip: stuck",
                       "events accumulating (Zeno): held for the rest of the step")
(INC_NO_FREE_MODE, INC_CYCLE, INC_SLIP_BLEW_UP, INC_ILL_POSED_SLIP, INC_ZENO) = range(5)
ZENO_EVENTS = 10    # events in one step after which the contact mode is held for the rest of it
EVENT_NAMES = {EV_TOUCHDOWN: "touchdown", EV_LIFTOFF: "liftoff", EV_FREE_SLIP: "free_slip",
               EV_FREE_STICK: "free_stick", EV_SUP_POINT: "support_point", EV_SUP_FLAT: "support_flat",
               EV_SUP_SLIP: "support_slip", EV_SUP_STICK: "support_stick", EV_STOP_HIT: "stop_hit",
               EV_STOP_RELEASE: "stop_release", EV_INCONSISTENT: "inconsistent_contact",
               EV_SUP_PULL: "support_pull", EV_SUP_PRESS: "support_press"}
# return codes of advance()
R_DONE, R_EXCHANGE, R_REPIVOT, R_SUP_LIFTOFF, R_FALL_LINK, R_FALL_HEAD, R_NONFINITE, R_SINGULAR, R_EVENTS = \
    0, 1, 2, 3, 4, 5, 6, 7, 8
# the event functions (events._event_values), one slot each: the free toe and heel
# touching down (G_FREE + pt), the pivoting support's other sole point coming down, the
# support's slip reversing, the free foot's slip reversing, rigid stop k hit (G_STOP + k)
G_FREE, G_SUP_POINT, G_SUP_SLIP, G_FREE_SLIP, G_STOP = 0, 2, 3, 4, 5
N_EVCAND = G_STOP + MAX_STOPS
TOL_F = 1e-9        # N: force thresholds (a contact force of -1e-9 N is still zero)
TOL_G = 1e-11       # m, m/s, rad: event location tolerance
TOL_P = 1e-9        # N s: an impulse of -1e-9 N s is round-off, not a pull
SLIP_C_MIN = 0.25   # the least F_SLIPC of a well-posed support slip (walks: 0.77-3.5; Painleve: <= 0)
V_WILD = 1e4        # rad/s, m/s: a rate no interval of a slipping support may reach (an ill-posed slip)
EVBUF = 64
#: step-size control (simulation.substep_tolerance, advance()): an interval is halved at most
#: this often (to 1/1024 of the sampling time), and a step may end at most this many
#: shortened intervals (beyond: R_EVENTS, a simulator failure)
MAX_HALVINGS = 10
MAX_SHORT_PASSES = 64
#: slots of cw.stats: halvings, shortened intervals, the largest error estimate seen
#: [rad/s, m/s], and the counts of intervals whose estimate exceeded 1e-3, 1e-2, 1e-1, 1
(ST_HALVINGS, ST_SHORT, ST_MAX_ERR, ST_OVER) = 0, 1, 2, 3
#: and the work counts: contact solves (stage calls) and event-function evaluations
ST_STAGES, ST_EVALS = ST_OVER + 4, ST_OVER + 5
ST_LEN = ST_OVER + 6

# rows of the scratch cw.adv, each owned by one user so that nothing a caller holds is
# overwritten by a helper it calls
(A_Q0, A_V0, A_K1Q, A_K1V, A_P1) = range(5)         # advance(): the interval's start and first stage
A_KQ, A_KV = 5, 9                                   # advance(): 4 rows each, the RK4 slopes
A_Q1, A_V1, A_PW = 13, 14, 15                       # advance(): the interval's end, its energies
A_G0, A_D0, A_G1, A_D1, A_GP, A_GDP = 16, 17, 18, 19, 20, 21   # advance(): event values
A_PWS = 22                                          # integrate._integrate_rest: 4 rows, stage powers
A_ZROW, A_ZP = 26, 27                               # frames._point_zv
A_VROW = 28                                         # frames._point_vel; impact's post-impact slip row
A_AROW = 29                                         # frames._point_acc
A_EVZV = 30                                         # events._event_values
A_CHKZV = 31                                        # _resting_and_pressing, _both_free_points_down
A_BASE, A_G1END = 32, 33                            # advance(): event floors, end values (cache)
A_RWP, A_FCZV, A_FALLP = 34, 35, 36                 # solve._assemble_rows, modes._free_consistent, events._fall_check
A_ROWS = 37

class Geo(Record):
    """The contact geometry and settings of one tree (``biped_sim.plant.make_geo``)."""


class CWork(Record):
    """The contact step's scratch arrays (:func:`cworkspace`)."""


@structref.register
class _GeoType(_RecordType):
    pass


@structref.register
class _CWorkType(_RecordType):
    pass


_record(Geo, _GeoType, "foot_body sup_body pts_free pts_sup foot_len pivot_is_toe mu_s mu_k alpha "
             "n_stops stop_idx stop_lim stop_sign check_body check_off head_body head_off "
             "fall_head_z need_airborne clearance stop_k stop_c rooted integrator sub_tol",
        defaults=(False, 0, 0.0))  # the plant always sets these from simulation.*
_record(CWork, _CWorkType, "WR Wp J Jd G X A rhsA sol phi rows_kind rows_pt qdd forces W_vpt "
               "gcache dcache gq gqd gmode gvalid adv advi vis visn S Y stats fq fvalid")


@nb.njit(cache=True)
def _new_geo(*args):
    return Geo(*args)


@nb.njit(cache=True)
def _new_cwork(*args):
    return CWork(*args)


Geo._new = _new_geo
CWork._new = _new_cwork

def cworkspace(n: int) -> CWork:
    z = np.zeros
    return CWork(WR=z((n, 3, 3)), Wp=z((n, 3)), J=z((MAX_ROWS, n)), Jd=z(MAX_ROWS), G=z((MAX_ROWS + 1, n)),
                 X=z((MAX_ROWS + 2, n)), A=z((MAX_ROWS + 1, MAX_ROWS + 1)), rhsA=z(MAX_ROWS + 1),
                 sol=z(MAX_ROWS + 1), phi=z(MAX_ROWS), rows_kind=np.zeros(MAX_ROWS, dtype=np.int64),
                 rows_pt=np.zeros(MAX_ROWS, dtype=np.int64), qdd=z(n), forces=z(F_LEN), W_vpt=z((2, 3)),
                 gcache=z(N_EVCAND), dcache=z(N_EVCAND), gq=z(n), gqd=z(n),
                 gmode=np.zeros(MODE_LEN, dtype=np.int64), gvalid=np.zeros(1, dtype=np.int64),
                 # scratch rows of advance()/helpers (A_* above), so that a step allocates nothing
                 adv=z((A_ROWS, max(n, N_EVCAND, N_POWERS))), advi=np.zeros(N_EVCAND, dtype=np.int64),
                 # the modes visited at the current instant (cycle detection in advance())
                 vis=np.zeros((MAX_VISITED, MODE_LEN), dtype=np.int64), visn=np.zeros(1, dtype=np.int64),
                 S=z((MAX_ROWS + 1, MAX_ROWS + 1)), Y=z(n),
                 # the step-size control's counts (ST_* below), kept over the run
                 stats=z(ST_LEN),
                 # the coordinates ws.R/ph and WR/Wp were last computed for (frames.frames_at)
                 fq=z(n), fvalid=np.zeros(1, dtype=np.int64))


# ----------------------------------------------------------------------------- mode accessors

@nb.njit(**_JIT)
def free_set(mode, n, out):
    """Fill ``out`` with the free coordinate indices for ``mode``; return their count."""
    k = 0
    if mode[M_Y1] == 1:
        out[k] = 0
        k += 1
    if mode[M_Q1] == 1:
        out[k] = 1
        k += 1
    for i in range(2, n):
        out[k] = i
        k += 1
    return k


@nb.njit(**_JIT)
def _free_contact(mode):
    """The free foot touches the floor (toe or heel)."""
    return mode[M_CT] == 1 or mode[M_CH] == 1


@nb.njit(**_JIT)
def _free_slipping(mode):
    """The free foot touches the floor and slips."""
    return (mode[M_CT] == 1 or mode[M_CH] == 1) and mode[M_FT] == SLIP


@nb.njit(**_JIT)
def _record(ev, evn, kind, arg, t):
    """Append the event (kind, arg, t [s from the call start]) to the buffer (dropped when full)."""
    i = evn[0]
    if i < ev.shape[0]:
        ev[i, 0] = kind
        ev[i, 1] = arg
        ev[i, 2] = t
        evn[0] = i + 1
