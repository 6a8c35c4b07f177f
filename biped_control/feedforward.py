"""Stepping and swinging feedforward torques (paper Eqs. 18-23).

D is the scalar feedforward gain of each case; ``t2`` is the time of the last support
exchange, so every term restarts at each step; "t < 1.0 s" in Eq. 20 is absolute
simulated time.  Indices are tree coordinates (q2, q3 support ankle and knee; q5, q6,
q7 free hip, knee, ankle; q8 waist).  The paper gives no sign convention, so each
term carries a configurable sign (open choices ``sign_t2`` ... ``sign_w8``).
"""

from __future__ import annotations

import math

import numpy as np

from .params import ControlParams


def feedforward_torque(*, t: float, t2: float, q7: float, free_floating: bool, support_side: str,
                       params: ControlParams, n: int = 18) -> np.ndarray:
    """tau_t + tau_w (n,) [N m] at time ``t`` [s] since start, last exchange ``t2`` [s],
    free ankle angle ``q7`` [rad], the free foot in the air or not, the support side."""
    f = params.ff
    D = params.d
    s = t - t2
    tau = np.zeros(n)
    tau[2] = params.sign_t2 * D * f["A_t2"] * math.sin(f["w_t2"] * s)                       # Eq. 18
    tau[3] = params.sign_t3 * D * (-f["A_t3"] + f["A_t3"] * math.sin(f["w_t3"] * s))        # Eq. 19
    if t < f["t5_switch_time_s"]:                                                            # Eq. 20
        tau[5] = params.sign_t5 * D * f["A_t51"] * math.cos(f["w_t51"] * s)
    else:
        tau[5] = params.sign_t5 * D * f["A_t52"] * math.cos(f["w_t52"] * s)
    tau[6] = params.sign_t6 * D * (-f["A_t6"] + f["A_t6"] * math.sin(f["w_t6"] * s))        # Eq. 21
    if free_floating and q7 <= f["q7_float_limit"]:                                          # Eq. 22
        tau[7] = params.sign_t7 * D * f["A_t71"]
    elif (not free_floating) and q7 >= f["q7_contact_limit"]:
        tau[7] = -params.sign_t7 * D * f["A_t72"]
    else:
        tau[7] = params.sign_t7 * D * f["A_t73"]
    w8 = D * f["A_w8"] * math.sin(f["w_w8"] * s)                                             # Eq. 23
    tau[8] = params.sign_w8 * (w8 if support_side == "right" else -w8)
    return tau
