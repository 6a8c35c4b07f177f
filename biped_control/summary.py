"""Walking metrics and energy of a run (paper section IV, Table II; model card "Evaluation").

Definitions:

* a step is one support exchange; step length is the forward (y) distance between
  successive support-foot (ankle) positions; velocity is the forward displacement of
  the pelvis over the run time;
* E_input = sum_i integral tau_i q_dot_i dt (Eq. 25), signed, integrated with the
  state's RK4 stages; E_Q = E_p + E_k + E_v at the end of the run (Eqs. 27-30), E_p
  from the links' COM heights above the floor; eta = E_Q / E_input (Eq. 31);
* average power: the paper does not define it, so three are reported: signed
  (E_input / T), absolute (mean of sum_i |tau_i q_dot_i|) and positive-only (mean of
  the positive part of each tau_i q_dot_i), sampled at the start of every period;
* losses: joint viscous, floor friction (slip), impact (floor and joint stops);
* ``fell`` is the robot falling; a run the simulator ended (``simulator_failure``: the
  reason) is not a fall and not a result; ``support_pull_*``: what the rooted support held
  (time, impulse of the pull, most negative normal force, episodes); ``inconsistent_contacts``:
  the steps where no rigid-contact mode was consistent (Painleve) and the mode was held.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from biped_sim.plant import EnergyBooks, Plant

from biped_sim.log import L_MODE, L_PABS, L_PELVY, L_PPOS, L_T, LOG_NAMES, mode_name

SUMMARY_FIELDS = (
    "case", "kpz", "d", "duration_s", "fell", "fall_time_s", "fall_reason", "interrupted", "steps",
    "step_length_m", "velocity_mps", "input_energy_j", "initial_mechanical_energy_j", "mechanical_energy_j",
    "energy_utilization", "average_power_signed_w", "average_power_abs_w", "average_power_positive_w",
    "viscous_loss_j", "friction_loss_j", "impact_loss_j", "stop_impact_loss_j", "energy_residual_j",
    "slip_events", "tiptoe_time_s", "forward_progress_m", "simulated_time_s", "wall_time_s", "real_time_factor",
    "simulator_failure", "support_pull_time_s", "support_pull_impulse_ns", "support_pull_min_force_n",
    "support_pulls", "inconsistent_contacts",
)


@dataclass(frozen=True)
class RunFacts:
    """What a walk summary is computed from, whether the run is in memory (:func:`summarize`)
    or read back from its bag (``analysis.report.summary_of``): one set of definitions."""
    t_ns: int                       # simulated time at the end [ns]
    dt_ns: int                      # sampling time [ns]
    log: np.ndarray                 # rows of LOG_NAMES
    books: EnergyBooks              # at the end of the run [J]
    E_Q0: float                     # initial mechanical energy [J]
    E_Q: float                      # final mechanical energy [J]
    steps: int                      # support exchanges
    support_positions: Sequence[float]   # forward (y) support-ankle positions [m]
    event_kinds: Sequence[str]      # kinds of the hybrid events, in order
    fall: Optional[Tuple[int, str]]  # the robot's fall: (t_ns, reason), or None
    simulator_failure: Optional[str]  # why the simulator ended the run, or None
    pull: Tuple[float, float, float]  # support pull: time [s], impulse [N s], min force [N]


def summary_fields(f: RunFacts, *, case, kpz, d, duration_s, interrupted: bool,
                   wall_time_s: Optional[float]) -> dict:
    """The SUMMARY_FIELDS of a run (the module doc has the definitions)."""
    b = f.books
    T = f.t_ns * 1e-9
    E_Q = f.E_Q
    log = f.log
    pos = np.asarray(f.support_positions)
    step_len = float(np.mean(np.diff(pos))) if len(pos) > 1 else 0.0
    progress = float(log[-1, L_PELVY] - log[0, L_PELVY]) if len(log) else 0.0
    tiptoe = 0.0
    if len(log):
        codes = log[:, L_MODE].astype(int)
        dt = f.dt_ns * 1e-9
        tiptoe = float(np.sum((codes % 3) != 0) * dt)   # support on its toe or heel (point contact)
    kinds = f.event_kinds
    out = {
        "case": case, "kpz": kpz, "d": d, "duration_s": duration_s,
        "fell": f.fall is not None,
        "fall_time_s": f.fall[0] * 1e-9 if f.fall is not None else None,
        "fall_reason": f.fall[1] if f.fall is not None else None,
        "interrupted": interrupted,
        "steps": f.steps, "step_length_m": step_len,
        "velocity_mps": progress / T if T > 0 else 0.0,
        "input_energy_j": b.input,
        "initial_mechanical_energy_j": f.E_Q0,
        "mechanical_energy_j": E_Q,
        "energy_utilization": E_Q / b.input if abs(b.input) > 1e-6 else None,
        "average_power_signed_w": b.input / T if T > 0 else 0.0,
        "average_power_abs_w": float(np.mean(log[:, L_PABS])) if len(log) else 0.0,
        "average_power_positive_w": float(np.mean(log[:, L_PPOS])) if len(log) else 0.0,
        "viscous_loss_j": b.viscous, "friction_loss_j": b.friction,
        "impact_loss_j": b.impact, "stop_impact_loss_j": b.stop_impact,
        "energy_residual_j": b.input - (E_Q - f.E_Q0) - b.losses(),
        "slip_events": sum(1 for k in kinds if k in ("free_slip", "support_slip")),
        "tiptoe_time_s": tiptoe,
        "forward_progress_m": progress,
        "simulated_time_s": T,
        "wall_time_s": wall_time_s,
        "real_time_factor": T / wall_time_s if wall_time_s is not None and wall_time_s > 0 else None,
        "simulator_failure": f.simulator_failure,
        "support_pull_time_s": f.pull[0], "support_pull_impulse_ns": f.pull[1],
        "support_pull_min_force_n": f.pull[2], "support_pulls": sum(1 for k in kinds if k == "support_pull"),
        "inconsistent_contacts": sum(1 for k in kinds if k == "inconsistent_contact"),
    }
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in out.items()}


def summarize(plant: Plant, log: np.ndarray, *, case, kpz: float, d: float, duration_s: float,
              wall_time_s: float, interrupted: bool = False) -> dict:
    """The summary.json fields from the plant's books and events and the run's log."""
    fell = plant.robot_fell
    sim = plant.fallen if (plant.fallen is not None and plant.fallen.simulator) else None
    pull = plant.support_pull
    facts = RunFacts(t_ns=plant.t_ns, dt_ns=plant.dt_ns, log=log, books=plant.books, E_Q0=plant.E_Q0,
                     E_Q=plant.mechanical_energy(), steps=plant.steps, support_positions=plant.support_positions,
                     event_kinds=[e.kind for e in plant.events],
                     fall=(plant.fallen.t_ns, plant.fallen.reason) if fell else None,
                     simulator_failure=None if sim is None else sim.reason,
                     pull=(pull.time_s, pull.impulse_ns, pull.min_force_n))
    return summary_fields(facts, case=case, kpz=kpz, d=d, duration_s=duration_s, interrupted=interrupted,
                          wall_time_s=wall_time_s)


def gait_timeline(log: np.ndarray) -> list[tuple[float, str]]:
    """(start time [s], mode name) of every gait-mode segment of a run."""
    out = []
    last = None
    for t_ns, code in zip(log[:, L_T], log[:, L_MODE]):
        if code != last:
            out.append((t_ns * 1e-9, mode_name(int(code))))
            last = code
    return out


def step_table(plant: Plant) -> list[dict]:
    """Per step: exchange time [s], step time [s], step length [m]."""
    times = [0.0] + [t * 1e-9 for t in plant.exchange_times_ns]
    pos = plant.support_positions
    return [{"step": i, "time_s": times[i], "step_time_s": times[i] - times[i - 1],
             "step_length_m": pos[i] - pos[i - 1]} for i in range(1, len(pos))]


__all__ = ["SUMMARY_FIELDS", "RunFacts", "summary_fields", "summarize", "gait_timeline", "step_table", "LOG_NAMES"]
