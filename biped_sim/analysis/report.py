"""The evaluation of a replayed run: the walk summary, the stability of the walking cycle, plots.

Summary
-------
:func:`summary_of` gives the fields of ``biped walk``'s ``summary.json``
(``biped_control.summary.SUMMARY_FIELDS`` plus ``settle_time_s``) with the same definitions,
computed only from the recorded messages (:class:`~biped_sim.analysis.replay.Replay`):

==============================  =============================================================
field                           from
==============================  =============================================================
steps, step_length_m            /gait/footstep (messages - 1; mean of the successive point.y)
duration_s, case, kpz, d        the bag's custom data (``vla_biped.*``), None if not recorded
fell, fall_time_s, fall_reason  the ``fall`` status of /gait/events (values t_ns, message)
interrupted                     ``run_end`` with message ``interrupted``
simulated_time_s                the last /clock
velocity_mps, forward_progress  pelvis COM y (forward kinematics of the recorded state) of the
                                first and the last period
energies, losses, residual      the last /energy (the books at the end of the run)
average_power_*                 per period: efforts of /joint_states at t_k+1 x velocities at t_k
slip_events                     /gait/events free_slip + support_slip
tiptoe_time_s                   /gait/mode (on change) over the periods
settle_time_s                   the step times (``biped_control.walk.settle_time``)
wall_time_s, real_time_factor   not recorded: None
==============================  =============================================================

Cycle stability
---------------
The Poincare section is the state at each support exchange, before re-rooting
(/gait/exchange_state), in the tree coordinates of the old support tree -- support-leg
relative, so every step (left or right) is the same section: ``SECTION`` = the waist q8 and
its rate, the stance and swing hip angles (q4, q5) and their rates.  With the section states
x_1..x_K (K = steps):

* transient: :func:`~biped_sim.analysis.floquet.transient_length` with ``TRANSIENT_TOL`` --
  the cycle is entered at the first step after which every section coordinate stays within
  10 % of its spread over the whole record (the standard deviation of that coordinate) of
  the mean of the remaining states; the transient lasts that many steps;
* Floquet multipliers: the affine least-squares return map x_{k+1} = A x_k + b
  (:func:`~biped_sim.analysis.floquet.fit_return_map`) over the steps from the start of the
  linear regime (the same criterion with ``LINEAR_TOL`` = 50 %) on, in coordinates scaled by
  their spread and reduced to the directions the record excites (singular values above
  ``RANK_TOL`` of the largest); the multipliers are A's eigenvalues, ``max_modulus < 1`` a
  (locally) stable cycle;
* spread: :func:`~biped_sim.analysis.floquet.cycle_spread` of the stable-phase section states
  (scaled units) and the RMS spread of each coordinate in its own unit.

Too few steps (a robot that falls early) give ``None`` with the reason, never a number.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Dict, List, Optional, Sequence

import numpy as np

from biped_control.loop import L_PABS, L_PELVY, L_PPOS, L_Q8, L_QD8, L_T, LOG_NAMES
from biped_control.summary import SUMMARY_FIELDS, step_table
from biped_control.walk import settle_time

from .floquet import cycle_spread, fit_return_map, transient_length
from .replay import LOG_COLS, Replay

#: section coordinates: (name, tree index, rate?)
SECTION = (('waist', 8, False), ('waist_dot', 8, True), ('stance_hip', 4, False), ('swing_hip', 5, False),
           ('stance_hip_dot', 4, True), ('swing_hip_dot', 5, True))
TRANSIENT_TOL = 0.1
LINEAR_TOL = 0.5
MIN_TAIL = 4
RANK_TOL = 1e-8
WALL_FIELDS = ('wall_time_s', 'real_time_factor')
CONFIG_FIELDS = ('case', 'kpz', 'd', 'duration_s')


# --------------------------------------------------------------------------- summary


def _custom(rep: Replay, key: str, conv):
    v = rep.custom_data.get(f'vla_biped.{key}')
    if v is None or v in ('None', ''):
        return None
    try:
        return conv(v)
    except (TypeError, ValueError):
        return None


def _steps_of(rep: Replay) -> SimpleNamespace:
    """The plant-like view ``step_table`` / ``settle_time`` take."""
    return SimpleNamespace(exchange_times_ns=rep.exchange_times_ns, support_positions=rep.support_positions)


def step_rows(rep: Replay) -> List[dict]:
    return step_table(_steps_of(rep))


def vision_of(rep: Replay) -> dict:
    """The walk summary's ``vision`` from the bag: the vision node's mode and settings
    (``/head_pose/status``) and, for the camera, the frames delivered and lost (the
    estimator's error statistics are the walk's; the bag holds /head_pose and
    /head_pose/ground_truth to compute them).  A bag without the status: ``mode`` null."""
    st = rep.vision_status
    if not st:
        return {"mode": None}
    if st.get("mode") != "camera":
        return {"mode": st.get("mode")}
    out = {"mode": "camera"}
    conv = {"pixel_noise_px": float, "frame_rate_hz": float, "latency_s": float, "seed": int}
    for k in ("pixel_noise_px", "frame_rate_hz", "latency_s", "policy", "seed", "target"):
        if k in st:
            try:
                out[k] = conv.get(k, str)(st[k])
            except ValueError:
                out[k] = st[k]
    good = rep.read.counts.get('/head_pose', 0)
    out["frames"] = good + rep.lost_frames
    out["lost_frames"] = rep.lost_frames
    return out


def summary_of(rep: Replay) -> dict:
    """The walk summary (SUMMARY_FIELDS + settle_time_s) from the replay; see the module doc."""
    log = rep.log
    T = rep.t_end_ns * 1e-9
    e = rep.energy or {}
    b_in = e.get('input', 0.0)
    E_Q = e.get('mechanical', 0.0)
    E_Q0 = e.get('initial_mechanical', 0.0)
    losses = (e.get('viscous', 0.0) + e.get('friction', 0.0) + e.get('impact', 0.0) + e.get('stop_impact', 0.0)
              - e.get('constraint_work', 0.0) - e.get('stop_work', 0.0))
    pos = np.asarray(rep.support_positions)
    steps = max(len(rep.footsteps) - 1, 0)
    step_len = float(np.mean(np.diff(pos))) if len(pos) > 1 else 0.0
    progress = float(log[-1, L_PELVY] - log[0, L_PELVY]) if len(log) else 0.0
    tiptoe = 0.0
    if len(log):
        codes = log[:, 8].astype(int)
        dt = rep.dt_ns * 1e-9
        tiptoe = float(np.sum((codes % 3) != 0) * dt)
    fall = rep.fall
    end = rep.run_end
    ev_kinds = [ev.kind for ev in rep.events]
    kpz = _custom(rep, 'kpz', float)
    d = _custom(rep, 'd', float)
    case = _custom(rep, 'case', int)
    out = {
        "case": case, "kpz": kpz, "d": d, "duration_s": _custom(rep, 'duration_s', float),
        "fell": fall is not None,
        "fall_time_s": None if fall is None else fall.t_ns * 1e-9,
        "fall_reason": None if fall is None else fall.detail,
        "interrupted": end is not None and end.detail == 'interrupted',
        "steps": steps, "step_length_m": step_len,
        "velocity_mps": progress / T if T > 0 else 0.0,
        "input_energy_j": b_in,
        "initial_mechanical_energy_j": E_Q0,
        "mechanical_energy_j": E_Q,
        "energy_utilization": E_Q / b_in if abs(b_in) > 1e-6 else None,
        "average_power_signed_w": b_in / T if T > 0 else 0.0,
        "average_power_abs_w": float(np.mean(log[:, L_PABS])) if len(log) else 0.0,
        "average_power_positive_w": float(np.mean(log[:, L_PPOS])) if len(log) else 0.0,
        "viscous_loss_j": e.get('viscous', 0.0), "friction_loss_j": e.get('friction', 0.0),
        "impact_loss_j": e.get('impact', 0.0), "stop_impact_loss_j": e.get('stop_impact', 0.0),
        "energy_residual_j": b_in - (E_Q - E_Q0) - losses,
        "slip_events": sum(1 for k in ev_kinds if k in ("free_slip", "support_slip")),
        "tiptoe_time_s": tiptoe,
        "forward_progress_m": progress,
        "simulated_time_s": T,
        "wall_time_s": None,
        "real_time_factor": None,
        "simulator_failure": None if rep.simulator_failure is None else rep.simulator_failure.detail,
        "support_pull_time_s": e.get('support_pull_time', 0.0),
        "support_pull_impulse_ns": e.get('support_pull_impulse', 0.0),
        "support_pull_min_force_n": e.get('support_pull_min_force', 0.0),
        "support_pulls": sum(1 for k in ev_kinds if k == 'support_pull'),
        "inconsistent_contacts": sum(1 for k in ev_kinds if k == 'inconsistent_contact'),
    }
    out = {k: (float(v) if isinstance(v, np.floating) else v) for k, v in out.items()}
    assert tuple(out) == SUMMARY_FIELDS
    out["vision"] = vision_of(rep)
    out["settle_time_s"] = settle_time(SimpleNamespace(plant=_steps_of(rep)))
    notes = run_notes(rep)
    if notes:
        out["notes"] = notes
    return out


def run_notes(rep: Replay) -> List[str]:
    """What the run itself reports that a reader of the summary must know (truncation,
    interruption, command timeouts)."""
    notes = []
    r = rep.read
    if r.truncated:
        e_at = '' if rep.energy_log_time_ns is None else \
            f'; the energy books are those of t = {rep.energy_log_time_ns * 1e-9:.4f} s (the last /energy read)'
        notes.append(f'truncated bag: read up to t = {rep.t_end_ns * 1e-9:.4f} s ({r.stop_reason}); '
                     f'the summary covers the run up to then{e_at}')
    end = rep.run_end
    if end is not None and end.detail == 'interrupted':
        notes.append(f'interrupted at t = {end.t_ns * 1e-9:.4f} s; the bag and the results cover the run '
                     'up to then')
    mc = rep.model_check
    if mc.get('urdf_matches') is False or (mc.get('pelvis_tf_max_error_m') or 0.0) > 1e-6:
        notes.append('the bag was recorded with another model than the one used here for the kinematics '
                     '(heights, pelvis y: velocity_mps, forward_progress_m); pass the run\'s model with --config')
    to = [e for e in rep.node_events if e.kind == 'command_timeout']
    if to:
        notes.append(f'{len(to)} command timeout(s) from t = {to[0].t_ns * 1e-9:.4f} s: the plant applied the '
                     f'{to[0].values.get("policy", "?")!r} policy'
                     + ('; the run ended: controller lost' if end is not None and end.detail == 'controller_lost'
                        else ''))
    return notes


# --------------------------------------------------------------------- cycle stability


def section_states(rep: Replay):
    """(exchange times [ns] (K,), section states X (K, len(SECTION)))."""
    t = np.array([x.t_ns for x in rep.exchanges], dtype=np.int64)
    X = np.array([[(x.qd if rate else x.q)[i] for _n, i, rate in SECTION] for x in rep.exchanges],
                 dtype=float).reshape(len(rep.exchanges), len(SECTION))
    return t, X


def _reduce(X: np.ndarray):
    """Scaled (by the coordinates' spread) and reduced (to the excited directions) section:
    (Z, r, back) with ``X ~= back(Z)``."""
    mu = X.mean(axis=0)
    sd = X.std(axis=0)
    sd[sd == 0] = 1.0
    Zs = (X - mu) / sd
    U, s, Vt = np.linalg.svd(Zs, full_matrices=False)
    if not len(s) or s[0] == 0:
        return Zs[:, :0], 0, None
    r = int(np.sum(s > RANK_TOL * s[0]))
    P = Vt[:r]
    return Zs @ P.T, r, (lambda z: mu + sd * (np.atleast_2d(z) @ P))


def _fixed_point(Z: np.ndarray, A: np.ndarray) -> Optional[np.ndarray]:
    """Fixed point z* = A z* + b of the affine return map fitted to Z (b recomputed as the
    mean offset, which is what the least squares with an intercept gives)."""
    zbar = Z.mean(axis=0)
    Y0, Y1 = Z[:-1] - zbar, Z[1:] - zbar
    b = (Y1 - Y0 @ A.T).mean(axis=0)
    try:
        return zbar + np.linalg.solve(np.eye(len(A)) - A, b)
    except np.linalg.LinAlgError:
        return None


def cycle_stability(rep: Replay) -> dict:
    """Transient, Floquet multipliers and spread of the walking cycle (module doc)."""
    t, X = section_states(rep)
    K = len(X)
    out: Dict[str, object] = {
        "section": [n for n, _i, _r in SECTION],
        "section_definition": "state at each support exchange before re-rooting (/gait/exchange_state), tree "
                              "coordinates of the old support tree: waist q8, q8_dot, stance hip q4, swing hip "
                              "q5, q4_dot, q5_dot",
        "n_sections": K,
        "transient_criterion": f"first step after which every section coordinate stays within {TRANSIENT_TOL:g} "
                               f"of its record-wide standard deviation of the mean of the remaining states "
                               f"(at least {MIN_TAIL} states)",
        "transient_steps": None, "transient_time_s": None,
        "floquet": None, "max_multiplier_modulus": None, "stable": None,
        "spread": None, "spread_per_coordinate": None, "fixed_point": None,
        "reason": None,
    }
    if K == 0 and '/gait/exchange_state' not in rep.read.topics:
        out["reason"] = "the bag does not record /gait/exchange_state (the state at the support exchanges)"
        return out
    fell = rep.fall
    why_fell = f" (fell at t = {fell.t_ns * 1e-9:.3f} s)" if fell is not None else ""
    if K < MIN_TAIL + 1:
        out["reason"] = (f"only {K} support exchange(s){why_fell}: the transient criterion needs at least "
                         f"{MIN_TAIL + 1} section states")
        return out
    k0 = transient_length(X=X, tol=TRANSIENT_TOL, min_tail=MIN_TAIL)
    if k0 is None:
        out["reason"] = f"the section states never settle into a cycle over {K} steps{why_fell}"
        return out
    out["transient_steps"] = int(k0)
    out["transient_time_s"] = float(t[k0] * 1e-9)
    tail = X[k0:]
    sd_all = X.std(axis=0)
    sd_all[sd_all == 0] = 1.0
    out["spread"] = cycle_spread(X=tail / sd_all)
    out["spread_per_coordinate"] = {n: float(np.sqrt(np.mean((tail[:, j] - tail[:, j].mean()) ** 2)))
                                    for j, (n, _i, _r) in enumerate(SECTION)}
    k_lin = transient_length(X=X, tol=LINEAR_TOL, min_tail=MIN_TAIL)
    k_lin = k0 if k_lin is None else min(k_lin, k0)
    Z, r, back = _reduce(X[k_lin:])
    if r == 0:
        out["reason"] = "the section states are constant: nothing excites the return map, no multiplier can be fitted"
        return out
    need = r + 3
    if len(Z) < need:
        out["reason"] = (f"{len(Z)} section states from the linear regime on (step {k_lin}); a {r}-dimensional "
                         f"return map needs at least {need}")
        return out
    est = fit_return_map(X=Z)
    mult = sorted(est.multipliers, key=lambda c: -abs(c))
    out["floquet"] = {
        "multipliers": [[float(c.real), float(c.imag)] for c in mult],
        "moduli": [float(abs(c)) for c in mult],
        "max_modulus": est.max_modulus,
        "residual": est.residual,
        "n_pairs": est.n_pairs,
        "dimension": r,
        "fit_from_step": int(k_lin),
        "fit": "affine least squares x_{k+1} = A x_k + b on the section scaled by its spread and reduced to the "
               f"excited directions (singular values > {RANK_TOL:g} of the largest), from the first step within "
               f"{LINEAR_TOL:g} of the spread (linear regime) on",
    }
    zs = _fixed_point(Z, est.A)
    if zs is not None and np.all(np.isfinite(zs)):
        out["fixed_point"] = {n: float(v) for (n, _i, _r), v in zip(SECTION, back(zs)[0])}
    out["max_multiplier_modulus"] = est.max_modulus
    out["stable"] = bool(est.max_modulus < 1.0)
    return out


# ------------------------------------------------------------------------------ files


def split_time(stab: dict, summary: dict) -> Optional[float]:
    """Where the phase portrait is split: the transient's end (section criterion), else the
    walk's settle time (step-time criterion), else None."""
    if stab.get("transient_time_s") is not None:
        return stab["transient_time_s"]
    return summary.get("settle_time_s")


def analysis_info(rep: Replay) -> dict:
    return {
        "bag": str(rep.path),
        "read": rep.read.as_dict(),
        "periods": int(len(rep.log)),
        "t_end_s": rep.t_end_ns * 1e-9,
        "dt_ns": rep.dt_ns,
        "custom_data": rep.custom_data,
        "model_check": rep.model_check,
        "energy_at_s": None if rep.energy_log_time_ns is None else rep.energy_log_time_ns * 1e-9,
        "node_events": [{"t_ns": e.t_ns, "kind": e.kind, "detail": e.detail, "values": e.values}
                        for e in rep.node_events],
        "notes": list(rep.notes) + ["wall_time_s and real_time_factor are not recorded in a bag: null"],
    }


def series_of(log: np.ndarray, dt_ns: int, *, rate_hz: float = 1000.0) -> np.ndarray:
    """The log decimated to at most ``rate_hz`` (what ``biped compare`` overlays)."""
    step = max(1, int(round(1e9 / rate_hz / max(dt_ns, 1))))
    return log[::step].copy()


def write_report(out, rep: Replay, *, plots_on: bool = True, model=None) -> dict:
    """summary.json, stability.json, analysis.json, gait_timeline.txt, steps.csv, events.csv,
    series.npz and (with ``plots_on``) the plots under ``out``.  Returns {'files', 'summary',
    'stability'}."""
    from biped_control import plots

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summary_of(rep)
    stab = cycle_stability(rep)
    rows = step_rows(rep)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "stability.json").write_text(json.dumps(stab, indent=2) + "\n")
    (out / "analysis.json").write_text(json.dumps(analysis_info(rep), indent=2, default=str) + "\n")
    from biped_control.walk import write_run_tables
    write_run_tables(out, rep.log, rows, rep.events)
    np.savez_compressed(out / "series.npz", log=series_of(rep.log, rep.dt_ns), columns=np.array(LOG_NAMES[:LOG_COLS]),
                        split_t=np.nan if split_time(stab, summary) is None else split_time(stab, summary))
    files = ["summary.json", "stability.json", "analysis.json", "gait_timeline.txt", "steps.csv", "events.csv",
             "series.npz"]
    if plots_on and len(rep.log):
        split = split_time(stab, summary)
        files += plots.write_run_plots(out, rep.log, rows, split_t=split, model=None)
        if model is not None and len(rep.qlog):
            plots.stick_strip(rep.qlog, out / "stick_figures.png", model=model)
            files.append("stick_figures.png")
        cycle_plot(rep, stab, out / "cycle.png")
        files.append("cycle.png")
    return {"files": files, "summary": summary, "stability": stab}


# ------------------------------------------------------------------------------ plots


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def cycle_plot(rep: Replay, stab: dict, path):
    """The Poincare section: distance of each section state from the cycle's fixed point per
    step (log scale, with the decay |lambda|max^k of the fitted map), and q8 against q8_dot at
    the exchanges."""
    plt = _plt()
    t, X = section_states(rep)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    k0 = stab.get("transient_steps")
    if len(X):
        sc = a2.scatter(X[:, 0], X[:, 1], c=np.arange(1, len(X) + 1), s=12, cmap="viridis")
        fig.colorbar(sc, ax=a2, label="step")
    if len(X) >= 2 and k0 is not None:
        sd = X.std(axis=0)
        sd[sd == 0] = 1.0
        fp = stab.get("fixed_point")
        ref = np.array([fp[n] for n, _i, _r in SECTION]) if fp is not None else X[k0:].mean(axis=0)
        dist = np.sqrt(np.sum(((X - ref) / sd) ** 2, axis=1))
        k = np.arange(1, len(X) + 1)
        a1.semilogy(k, np.maximum(dist, 1e-16), "o-", ms=3, lw=0.8,
                    label="|x_k - x*| (scaled; x* = " + ("fitted fixed point)" if fp is not None else "tail mean)"))
        lm = stab.get("max_multiplier_modulus")
        if lm is not None and lm > 0:
            fs = stab["floquet"]["fit_from_step"]
            kk = np.arange(fs + 1, len(X) + 1)
            a1.semilogy(kk, dist[fs] * lm ** (kk - kk[0]), "--", lw=0.8, color="C3",
                        label=f"|lambda|max^k = {lm:.3f}^k")
        a1.axvline(k0 + 1, color="0.5", lw=0.8, ls=":", label=f"cycle from step {k0 + 1}")
        a1.legend(fontsize=7)
    else:
        import textwrap
        a1.text(0.5, 0.5, textwrap.fill(stab.get("reason") or "no section states", 45), ha="center", va="center",
                fontsize=8, transform=a1.transAxes)
        a1.set_xticks([])
        a1.set_yticks([])
    a1.set_xlabel("step")
    a1.set_ylabel("distance from the cycle")
    a1.set_title("return to the cycle", fontsize=9)
    a2.set_xlabel("q8 at exchange [rad]")
    a2.set_ylabel("q8_dot at exchange [rad/s]")
    a2.set_title("Poincare section", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def phase_overlay(series: Sequence[np.ndarray], labels: Sequence[str], path, *, splits=None):
    """q8 against q8_dot of several runs (stable phase where a split is known)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    for i, (lg, lab) in enumerate(zip(series, labels)):
        if not len(lg):
            continue
        s = None if splits is None else splits[i]
        m = np.ones(len(lg), bool) if s is None or not math.isfinite(s) else lg[:, L_T] * 1e-9 >= s
        if not m.any():
            m[:] = True
        ax.plot(lg[m, L_Q8], lg[m, L_QD8], lw=0.6, color=f"C{i % 10}",
                label=lab + ("" if s is None or not math.isfinite(s) else f" (t >= {s:.1f} s)"))
    ax.set_xlabel("q8 [rad]")
    ax.set_ylabel("q8_dot [rad/s]")
    ax.set_title("waist joint q8")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- compare

STABILITY_COLUMNS = (("transient_steps", "transient [steps]"), ("max_multiplier_modulus", "largest Floquet multiplier modulus"),
                     ("spread", "cycle spread"))


def table_columns():
    from biped_control.cli import TABLE_COLUMNS
    return (("run", "run"),) + tuple(TABLE_COLUMNS) + STABILITY_COLUMNS


def write_table(out: Path, rows: List[dict]) -> List[str]:
    """table.md (Table II style) and table.csv of ``rows`` (summary + stability fields + 'run')."""
    from biped_control.cli import write_table as write_columns
    return write_columns(out, rows, table_columns())


__all__ = ["summary_of", "cycle_stability", "section_states", "write_report", "write_table", "step_rows",
           "cycle_plot", "phase_overlay", "series_of", "split_time", "run_notes", "SECTION", "WALL_FIELDS",
           "CONFIG_FIELDS"]
