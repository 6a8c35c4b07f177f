"""The evaluation of a replayed run: the walk summary, the stability of the walking cycle, plots.

Summary
-------
:func:`summary_of` gives the fields of ``biped walk``'s ``summary.json``
(``biped_control.summary.SUMMARY_FIELDS`` plus ``settle_time_s``) with the same definitions,
computed only from the recorded messages (:class:`~vla_biped.analysis.replay.Replay`):

==============================  =============================================================
field                           from
==============================  =============================================================
steps, step_length_m            /gait/footstep (messages - 1; mean of the successive point.y)
duration_s, case, kpz, d        the bag's custom data (``vla_biped.*``), None if not recorded
fell, fall_time_s, fall_reason  the ``fall`` status of /gait/events (values t_ns, message)
interrupted                     ``run_end`` with message ``interrupted``
simulated_time_s                the last /clock or state (the same: the plant puts a /clock at the end)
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
relative: ``SECTION`` = the waist q8 and its rate, the stance and swing hip angles (q4, q5)
and their rates.  The waist swings with the supporting side, so the states alternate
between a left- and a right-support cluster: the walking cycle is a **stride** (two steps).
:func:`~biped_control.floquet.analyse_cycle` gives, from the section states
x_1..x_K (K = steps) and their old support sides:

* transient: the cycle is entered at the first step after which every section coordinate
  stays within ``TRANSIENT_TOL`` (10 %) of its **cycle size** of its side's settled value
  (the mean of that side's remaining states).  The cycle size of a coordinate
  (:func:`cycle_size`) is its RMS swing about its mean over the recorded motion (q8, q8_dot
  from every period, q4, q5 from the tree-coordinate log, their rates from its differences
  within a support phase), so small chaotic scatter of the exchange states passes while a
  drift or a large scatter fails, and the reason names the coordinate that fails;
* the stride map's Floquet multipliers: the affine least-squares map x_{k+2} = A x_k + b
  of each supporting side (every second exchange) from the start of the linear regime (the
  same criterion with ``LINEAR_TOL`` = 50 %) on, in coordinates scaled by the cycle size and
  reduced to the directions the record excites (singular values above ``RANK_TOL`` of the
  largest); the headline (``floquet``, ``max_multiplier_modulus``) is the side with the
  larger modulus, ``max_multiplier_modulus < 1`` a (locally) stable cycle; where a symmetric
  gait settled too late for a map per side (dimension + 3 states each), the headline is the
  mirrored step map's (below), its largest modulus squared (``floquet.map`` says which);
* symmetry: the states of right-support exchanges mirrored into the left-support frame
  (:func:`mirror_map`: the model's left/right reflection, q8 and q10 sign-flipped, the arms
  swapped); the distance between the two sides' fixed points decides whether the gait is
  symmetric, and a symmetric gait is a period-1 orbit of the mirrored step map (every
  exchange), whose multipliers squared are the second estimate of the stride's;
* spread: the RMS distance of the settled section states from their side's mean (in units
  of the cycle size) and per coordinate in its own unit.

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

from biped_sim.log import L_Q8, L_QD8, L_T, LOG_NAMES
from biped_control.summary import SUMMARY_FIELDS, RunFacts, step_table, summary_fields
from biped_control.plots import pyplot
from biped_control.walk import settle_time
from biped_sim.plant import EnergyBooks

from biped_control.cycle import (LINEAR_TOL, MIN_TAIL, RANK_TOL, SECTION, SECTION_NAMES, SECTION_UNITS,
                                 TRANSIENT_TOL, cycle_size_of, section_of)
from biped_control.floquet import analyse_cycle
from .replay import LOG_COLS, Replay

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
    e = rep.energy or {}
    books = EnergyBooks(input=e.get('input', 0.0), viscous=e.get('viscous', 0.0), friction=e.get('friction', 0.0),
                        impact=e.get('impact', 0.0), stop_impact=e.get('stop_impact', 0.0),
                        constraint_work=e.get('constraint_work', 0.0), stop_work=e.get('stop_work', 0.0))
    fall = rep.fall
    end = rep.run_end
    facts = RunFacts(t_ns=rep.t_end_ns, dt_ns=rep.dt_ns, log=rep.log, books=books,
                     E_Q0=e.get('initial_mechanical', 0.0), E_Q=e.get('mechanical', 0.0),
                     steps=max(len(rep.footsteps) - 1, 0), support_positions=rep.support_positions,
                     event_kinds=[ev.kind for ev in rep.events],
                     fall=None if fall is None else (fall.t_ns, fall.detail),
                     simulator_failure=None if rep.simulator_failure is None else rep.simulator_failure.detail,
                     pull=(e.get('support_pull_time', 0.0), e.get('support_pull_impulse', 0.0),
                           e.get('support_pull_min_force', 0.0)))
    out = summary_fields(facts, case=_custom(rep, 'case', int), kpz=_custom(rep, 'kpz', float),
                         d=_custom(rep, 'd', float), duration_s=_custom(rep, 'duration_s', float),
                         interrupted=end is not None and end.detail == 'interrupted', wall_time_s=None)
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
    """(exchange times [ns] (K,), section states X (K, len(SECTION)), old support sides (K,))
    of the bag's exchanges (:func:`biped_control.cycle.section_of`)."""
    return section_of(rep.exchanges)


def mirror_map(model):
    """The model's left/right reflection (x -> -x, the sagittal plane) as a map of tree
    coordinates: ``(perm, sign)`` such that the state q of the tree rooted at one foot and
    ``q'`` with ``q'[perm] = sign * q`` of the tree rooted at the other foot are mirror images
    (rates alike).  ``perm`` pairs the bodies with left and right swapped (the arms 11-13 and
    14-16); ``sign`` is -1 for a rotation whose axis the reflection keeps (about y or z: the
    waist q8 as a roll or a twist, the trunk roll q10) and +1 for one about x (pitch) and for
    the slip y1.  Derived from the two trees, and refused (``ValueError``) for a body that is
    not mirror symmetric."""
    from biped_sim.tree import PRISMATIC, Root

    L, R = model.tree(Root('left', 'toe')), model.tree(Root('right', 'toe'))
    Mx = np.diag([-1.0, 1.0, 1.0])
    swap = {'left': 'right', 'right': 'left'}

    def swapped(name):
        for a, b in swap.items():
            if name.startswith(a + '_'):
                return b + name[len(a):]
        return name

    perm = np.array([R.body_names.index(swapped(b)) for b in L.body_names])
    sign = np.ones(L.n)
    for i, j in enumerate(perm):
        c = float(Mx @ L.axis[i] @ R.axis[j])
        same = (np.allclose(Mx @ L.p_hat[i], R.p_hat[j], atol=1e-12) and np.allclose(Mx @ L.com[i], R.com[j], atol=1e-12)
                and abs(L.mass[i] - R.mass[j]) <= 1e-12 and abs(abs(c) - 1.0) <= 1e-12)
        if not same:
            raise ValueError(f'the model is not mirror symmetric at {L.body_names[i]!r} / {R.body_names[j]!r}')
        sign[i] = c if L.jtype[i] == PRISMATIC else -c    # an angle is a pseudovector's component
    return perm, sign


def mirror_state(q: np.ndarray, perm: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """The mirror image of tree coordinates ``q`` (:func:`mirror_map`) in the other foot's tree."""
    out = np.empty_like(np.asarray(q, dtype=float))
    out[..., perm] = sign * np.asarray(q, dtype=float)
    return out


def section_mirror(model) -> np.ndarray:
    """The sign of each ``SECTION`` coordinate under the reflection (its tree index must map
    to itself, as q4, q5 and q8 do)."""
    perm, sign = mirror_map(model)
    for n, i, _r in SECTION:
        if perm[i] != i:
            raise ValueError(f'section coordinate {n} (q{i}) is not its own mirror image')
    return np.array([sign[i] for _n, i, _r in SECTION])


def cycle_size(rep: Replay, X: np.ndarray):
    """Each section coordinate's cycle size from the bag's logs
    (:func:`biped_control.cycle.cycle_size_of`): (scale, {coordinate: where it came from})."""
    return cycle_size_of(log=rep.log, qlog=rep.qlog, dt_ns=rep.dt_ns, X=X)


def cycle_stability(rep: Replay, model=None) -> dict:
    """Transient, stride-map Floquet multipliers, mirrored step map, symmetry and spread of the
    walking cycle (module doc).  ``model``: whose left/right reflection mirrors the states
    (default: the installed model; it depends only on the joint axes)."""
    if model is None:
        from biped_sim.model import load
        model = load()
    t, X, sides = section_states(rep)
    K = len(X)
    names = list(SECTION_NAMES)
    out: Dict[str, object] = {
        "section": names,
        "section_definition": "state at each support exchange before re-rooting (/gait/exchange_state), tree "
                              "coordinates of the old support tree: waist q8, q8_dot, stance hip q4, swing hip "
                              "q5, q4_dot, q5_dot",
        "n_sections": K,
        "transient_criterion": f"first step after which every section coordinate stays within {TRANSIENT_TOL:g} "
                               "of its cycle size (RMS swing over the recorded motion) of its supporting side's "
                               f"settled value (the mean of that side's remaining states; at least {MIN_TAIL} per "
                               "side)",
        "transient_steps": None, "transient_time_s": None, "failing_coordinate": None,
        "floquet": None, "max_multiplier_modulus": None, "stable": None,
        "spread": None, "spread_per_coordinate": None, "fixed_point": None,
        "symmetric": None, "asymmetry": None, "stride": None, "mirrored": None, "cycle_size": None,
        "mirror": None, "reason": None,
    }
    if K == 0 and '/gait/exchange_state' not in rep.read.topics:
        out["reason"] = "the bag does not record /gait/exchange_state (the state at the support exchanges)"
        return out
    fell = rep.fall
    why_fell = f" (fell at t = {fell.t_ns * 1e-9:.3f} s)" if fell is not None else ""
    if K < 2 * MIN_TAIL:
        out["reason"] = (f"only {K} support exchange(s){why_fell}: the stride criterion needs at least "
                         f"{MIN_TAIL} section states of each supporting side")
        return out
    scale, src = cycle_size(rep, X)
    out["cycle_size"] = {n: float(v) for n, v in zip(names, scale)}
    out["cycle_size_from"] = src
    mirror = section_mirror(model)
    out["mirror"] = {n: float(v) for n, v in zip(names, mirror)}
    res = analyse_cycle(t_ns=t, X=X, sides=sides, scale=scale, mirror=mirror, names=names,
                        units=SECTION_UNITS, tol=TRANSIENT_TOL, linear_tol=LINEAR_TOL, min_tail=MIN_TAIL,
                        rank_tol=RANK_TOL)
    out.update(res)
    if res["reason"] is not None:
        out["reason"] = res["reason"] + why_fell
    stride = res["stride"]
    if stride is not None:
        out["floquet"] = {k: stride[k] for k in ("multipliers", "moduli", "max_modulus", "residual", "n_pairs",
                                                   "dimension", "fit_from_step", "side", "fit")}
        out["floquet"]["map"] = "stride"
        out["fixed_point"] = stride["fixed_point"]
    elif res.get("headline_map") == "mirrored":
        mm = res["mirrored"]["map"]
        # the mirrored step map's multipliers mu; over a stride they are mu^2
        out["floquet"] = {k: mm[k] for k in ("multipliers", "moduli", "max_modulus", "residual", "n_pairs",
                                             "dimension", "fit_from_step")}
        out["floquet"].update(map="mirrored", stride_equivalent_moduli=res["mirrored"]["stride_equivalent_moduli"],
                              fit="affine least squares y_{k+1} = A y_k + b over every exchange, the right-support "
                                  "states mirrored into the left-support frame (a symmetric gait: period 1), "
                                  "scaled by the cycle size and reduced to the excited directions; too few states "
                                  "per side for the stride map; over a stride the multipliers are mu^2")
        out["fixed_point"] = mm["fixed_point"]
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


def write_report(out, rep: Replay, *, plots_on: bool = True, model=None, model_choice=None) -> dict:
    """summary.json, stability.json, analysis.json, gait_timeline.txt, steps.csv, events.csv,
    series.npz and (with ``plots_on``) the plots under ``out``.  ``model_choice``: where the
    model for the kinematics came from (:class:`~vla_biped.analysis.bag_model.ModelChoice`),
    for analysis.json.  Returns {'files', 'summary', 'stability'}."""
    from biped_control import plots

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summary_of(rep)
    stab = cycle_stability(rep, model)
    rows = step_rows(rep)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "stability.json").write_text(json.dumps(stab, indent=2) + "\n")
    info = analysis_info(rep)
    if model_choice is not None:
        info["model"] = model_choice.as_dict()
    (out / "analysis.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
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


def cycle_plot(rep: Replay, stab: dict, path):
    """The Poincare section of the stride: the distance of each section state from its
    supporting side's fixed point per step (units of the cycle size, log scale, with the
    decay |lambda|max^(k/2) of the fitted stride map), and q8 against q8_dot at the
    exchanges, left- and right-support ones marked apart, with the two fixed points and the
    right side's mirror image."""
    plt = pyplot()
    t, X, sides = section_states(rep)
    sides = np.asarray(sides)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    k0 = stab.get("transient_steps")
    names = list(SECTION_NAMES)
    marker = {"left": "o", "right": "^"}
    if len(X):
        for s in ("left", "right"):
            m = sides == s
            if m.any():
                sc = a2.scatter(X[m, 0], X[m, 1], c=np.arange(1, len(X) + 1)[m], s=14, cmap="viridis",
                                marker=marker[s], vmin=1, vmax=len(X), label=f"{s} support")
        fig.colorbar(sc, ax=a2, label="step")
    asym = stab.get("asymmetry") or {}
    fps = asym.get("fixed_points")
    if fps:
        for s in ("left", "right"):
            a2.plot(fps[s]["waist"], fps[s]["waist_dot"], "x", color="C3", ms=9, mew=2)
        mir = stab.get("mirror") or {n: 1.0 for n in names}
        a2.plot(mir["waist"] * fps["right"]["waist"], mir["waist_dot"] * fps["right"]["waist_dot"], "+",
                color="C1", ms=10, mew=1.5, label="right fixed point mirrored")
    if len(X):
        a2.legend(fontsize=7)
    scale = stab.get("cycle_size")
    if len(X) >= 2 and k0 is not None and scale is not None:
        sd = np.array([scale[n] for n in names])
        ref = {s: (np.array([fps[s][n] for n in names]) if fps else X[k0:][sides[k0:] == s].mean(axis=0))
               for s in ("left", "right")}
        dist = np.array([np.sqrt(np.sum(((x - ref[s]) / sd) ** 2)) for x, s in zip(X, sides)])
        k = np.arange(1, len(X) + 1)
        for s in ("left", "right"):
            m = sides == s
            a1.semilogy(k[m], np.maximum(dist[m], 1e-16), marker[s] + "-", ms=3, lw=0.8,
                        label=f"{s} support: |x_k - x*_{s[0].upper()}|")
        lm = stab.get("max_multiplier_modulus")
        if lm is not None and lm > 0:
            fs = stab["floquet"]["fit_from_step"]
            kk = np.arange(fs + 1, len(X) + 1)
            a1.semilogy(kk, max(dist[fs], 1e-16) * lm ** ((kk - kk[0]) / 2), "--", lw=0.8, color="C3",
                        label=f"stride |lambda|max^(k/2), |lambda|max = {lm:.3f}")
        a1.axvline(k0 + 1, color="0.5", lw=0.8, ls=":", label=f"cycle from step {k0 + 1}")
        a1.legend(fontsize=7)
    else:
        import textwrap
        a1.text(0.5, 0.5, textwrap.fill(stab.get("reason") or "no section states", 45), ha="center", va="center",
                fontsize=8, transform=a1.transAxes)
        a1.set_xticks([])
        a1.set_yticks([])
    a1.set_xlabel("step")
    a1.set_ylabel("distance from the side's fixed point [cycle sizes]")
    a1.set_title("return to the cycle (stride map)", fontsize=9)
    a2.set_xlabel("q8 at exchange [rad]")
    a2.set_ylabel("q8_dot at exchange [rad/s]")
    sym = stab.get("symmetric")
    a2.set_title("Poincare section" + ("" if sym is None else (" (symmetric gait)" if sym else
                                                                " (asymmetric gait)")), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def phase_overlay(series: Sequence[np.ndarray], labels: Sequence[str], path, *, splits=None):
    """q8 against q8_dot of several runs (stable phase where a split is known)."""
    plt = pyplot()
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

STABILITY_COLUMNS = (("transient_steps", "transient [steps]"), ("transient_time_s", "transient [s]"),
                     ("max_multiplier_modulus", "largest Floquet multiplier modulus (stride)"),
                     ("spread", "cycle spread"), ("symmetric", "symmetric"))


def table_columns():
    from vla_biped.cli_walk import TABLE_COLUMNS
    return (("run", "run"),) + tuple(TABLE_COLUMNS) + STABILITY_COLUMNS


def write_table(out: Path, rows: List[dict]) -> List[str]:
    """table.md (Table II style) and table.csv of ``rows`` (summary + stability fields + 'run')."""
    from vla_biped.cli_walk import write_table as write_columns
    return write_columns(out, rows, table_columns())


__all__ = ["summary_of", "cycle_stability", "section_states", "mirror_map", "mirror_state", "section_mirror",
           "cycle_size", "write_report", "write_table", "step_rows",
           "cycle_plot", "phase_overlay", "series_of", "split_time", "run_notes", "SECTION", "WALL_FIELDS",
           "CONFIG_FIELDS"]
