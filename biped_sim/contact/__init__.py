"""Hybrid contact dynamics kernel (numba): contact forces, friction, impacts, events.

The supporting foot is the root of the tree: its contact is the locked or free
coordinates y1 (slip) and q1 (pivot), so the dimension of Eq. 15 changes with the
gait mode.  The other foot's heel and toe points, and the joint range stops, are
unilateral constraints solved together with Eq. 15 at every RK4 stage:

    M_ff q_ddot_f = tau_f - h_f - g_f - D q_dot_f + sum_r G_r^T lambda_r + e_y1 (-mu_k s N_sup)
    J_r q_ddot    = -J_dot_r q_dot - 2 a J_r q_dot - a^2 phi_r          (each active row r)

Sticking contact rows are the point's y and z (G = J); a slipping point has only its
normal row with the kinetic friction folded into its force column
(G = J_z - mu_k s J_y, s the sign of the slip velocity).  A slipping support foot
gets the kinetic friction -mu_k s N_sup on y1 (Eq. 14) where N_sup, the support's
normal force, is itself affine in q_ddot (``ws.ar``).  ``a`` is a Baumgarte rate that
only corrects round-off drift.

Both sole points of a foot lying on the floor have the same horizontal velocity
(a flat foot only pitches), so a foot sticks or slips as a whole: one tangential
row carries its friction, whose cone is checked against the sum of its normal forces.

Everything here is compiled and allocation-free; :mod:`biped_sim.plant` drives it
and owns the decisions that change the tree (support exchange).  One interval of
:func:`advance` is the pipeline of the stage modules, each depending only on those
before it, ``advance(kt, geo, hs, tau, dt, sc)`` taking the hybrid state and the scratch as
the records of :mod:`.state`:

=================  ====================================================================
module             stage
=================  ====================================================================
``layout``         the slots of the mode/forces/books/event arrays, ``Geo``, the scratch
``state``          the step's records: ``HybridState`` (advanced), ``Scratch`` (written)
``frames``         kinematics: world frames, points, Jacobian rows, J_dot q_dot
``stops``          the joint stop model (rigid rows and events, or spring forces)
``solve``          forces: the rows and ``stage`` (accelerations and contact forces)
``events``         event functions, their roots, the resting-point and fall checks
``modes``          the free foot's consistent mode (complementarity by enumeration)
``impact``         plastic impacts, the support sticking, holds
``checks``         force-decided transitions at the start state
``integrate``      the interval's one-step scheme (RK4, Heun, semi-implicit Euler) and its books
``advance``        the step: stage -> checks -> integrate -> events -> impact, repeated
=================  ====================================================================
"""

from .advance import advance
from .frames import frames_at, point_bias_acc, point_jac_row, point_row, point_world, world_frames
from .impact import impact
from .layout import (ST_EVALS, ST_HALVINGS, ST_LEN, ST_STAGES, ST_MAX_ERR, ST_OVER, ST_SHORT, AIR, B_CON, B_FRIC, B_IMPACT, B_INPUT, B_LEN, B_PULLI, B_PULLMIN, B_PULLT, B_STOP,
                     B_STOPIMP, B_VISC, EV_FREE_SLIP, EV_FREE_STICK, EV_INCONSISTENT, EV_LIFTOFF,
                     EV_STOP_HIT, EV_STOP_RELEASE, EV_SUP_FLAT, EV_SUP_POINT, EV_SUP_PRESS, EV_SUP_PULL,
                     EV_SUP_SLIP, EV_SUP_STICK, EV_TOUCHDOWN, EVBUF, EVENT_NAMES, F_FSLIPC, F_FSUP, F_LEN,
                     F_LN, F_LT, F_NHEEL, F_NSUP, F_NTOE, F_PCON, F_PFRIC, F_PSTOP, F_SLIPC, F_STOP, F_TAU1,
                     FS_ANCHOR, FS_LEN, FS_ROOTZ, G_FREE, G_FREE_SLIP, G_STOP, G_SUP_POINT, G_SUP_SLIP,
                     INC_CYCLE, INC_ILL_POSED_SLIP, INC_NO_FREE_MODE, INC_SLIP_BLEW_UP, INC_ZENO,
                     INCONSISTENT_DETAIL, LOCK_Q1, LOCK_Y1, M_AIRBORNE, M_AP, M_CH, M_CT, M_FS, M_FT,
                     M_HOLD, M_JUSTLEFT, M_PULL, M_Q1, M_SLIPBLOCK, M_SS, M_STOP, M_Y1, MAX_ROWS, MAX_STOPS,
                     MAX_VISITED, MODE_LEN, N_EVCAND, N_POWERS, NO_LOCK, NO_POINT, NO_STOP, R_DONE, R_EVENTS,
                     R_EXCHANGE, R_FALL_HEAD, R_FALL_LINK, R_NONFINITE, R_REPIVOT, R_SINGULAR, R_SUP_LIFTOFF,
                     ROW_LOCK, ROW_NORMAL, ROW_STOP, ROW_TANGENT, SLIP, SLIP_C_MIN, STICK, TANG_FORCE_STICK,
                     TANG_MODE, TANG_TRY_STICK, TOL_F, TOL_G, TOL_P, V_WILD, ZENO_EVENTS, CWork, Geo,
                     cworkspace, free_set)
from .integrate import INT_EULER, INT_HEUN, INT_RK4, INTEGRATORS
from .solve import stage
from .state import HybridState, Modes, Scratch, scratch

__all__ = [
    "advance", "impact", "stage", "free_set", "world_frames", "frames_at", "point_world", "point_row", "point_jac_row", "point_bias_acc",
    "Geo", "CWork", "cworkspace", "HybridState", "Scratch", "scratch", "Modes",
    "AIR", "STICK", "SLIP",
    "M_Y1", "M_Q1", "M_SS", "M_CT", "M_CH", "M_FT", "M_FS", "M_AP", "M_AIRBORNE", "M_JUSTLEFT", "M_PULL",
    "M_SLIPBLOCK", "M_HOLD", "M_STOP", "MAX_VISITED", "MAX_STOPS", "MODE_LEN", "MAX_ROWS",
    "F_NSUP", "F_FSUP", "F_TAU1", "F_NHEEL", "F_NTOE", "F_LN", "F_LT", "F_PFRIC", "F_PCON", "F_PSTOP", "F_SLIPC",
    "F_FSLIPC", "F_STOP", "F_LEN",
    "B_INPUT", "B_VISC", "B_FRIC", "B_CON", "B_STOP", "B_IMPACT", "B_STOPIMP", "B_PULLT", "B_PULLI", "B_PULLMIN",
    "B_LEN", "N_POWERS", "FS_ANCHOR", "FS_ROOTZ", "FS_LEN",
    "ROW_LOCK", "ROW_NORMAL", "ROW_TANGENT", "ROW_STOP", "NO_POINT", "NO_LOCK", "NO_STOP", "LOCK_Y1", "LOCK_Q1",
    "TANG_MODE", "TANG_TRY_STICK", "TANG_FORCE_STICK",
    "EV_TOUCHDOWN", "EV_LIFTOFF", "EV_FREE_SLIP", "EV_FREE_STICK", "EV_SUP_POINT", "EV_SUP_FLAT", "EV_SUP_SLIP",
    "EV_SUP_STICK", "EV_STOP_HIT", "EV_STOP_RELEASE", "EV_INCONSISTENT", "EV_SUP_PULL", "EV_SUP_PRESS",
    "INCONSISTENT_DETAIL", "INC_NO_FREE_MODE", "INC_CYCLE", "INC_SLIP_BLEW_UP", "INC_ILL_POSED_SLIP", "INC_ZENO",
    "ST_HALVINGS", "ST_SHORT", "ST_STAGES", "ST_EVALS", "ST_MAX_ERR", "ST_OVER", "ST_LEN",
    "ZENO_EVENTS", "EVENT_NAMES", "EVBUF",
    "R_DONE", "R_EXCHANGE", "R_REPIVOT", "R_SUP_LIFTOFF", "R_FALL_LINK", "R_FALL_HEAD", "R_NONFINITE", "R_SINGULAR",
    "R_EVENTS",
    "G_FREE", "G_SUP_POINT", "G_SUP_SLIP", "G_FREE_SLIP", "G_STOP", "N_EVCAND",
    "TOL_F", "TOL_G", "TOL_P", "SLIP_C_MIN", "V_WILD",
    "INTEGRATORS", "INT_RK4", "INT_HEUN", "INT_EULER",
]
