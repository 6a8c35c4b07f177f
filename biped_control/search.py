"""Systematic search over the model card's open choices (``biped search``).

Every open choice is a search variable within its documented range: continuous ones
directly, discrete ones (axes, points, signs, rules) and optional ones (a stop that
may be off) through a continuous variable that is rounded, so that one CMA-ES
(the ``cma`` package) proposes all of them; the paper's numbers are never touched.
A candidate is scored by how the five paper cases walk with it, over a screening
horizon: time before a fall, support exchanges, forward progress and a plausible
posture (head well above the waist).  No number of the paper's Table II enters.
The trace of every evaluation is kept (CSV); the best set is written as a complete
model file that ``biped walk --config FILE`` takes; ``--resume`` continues a search
from its saved optimiser state.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from biped_sim.config import _NULLABLE_CHOICES, ConfigError, _PAIR_CHOICES, DEFAULT_MODEL_PATH, ModelConfig, load_model, with_choices
from biped_sim.model import model_from_config

from biped_sim.log import L_HEADZ, L_WAISTZ

from .loop import ClosedLoop
from .params import control_params


@dataclass(frozen=True)
class Var:
    name: str
    kind: str                    # "float", "choice", "pair" (a [low, high] stop), "optional" (float or null)
    lo: float = 0.0
    hi: float = 1.0
    choices: tuple = ()


# Open choices the search does not vary, with the reason: without the airborne rule a
# double support "exchanges" back and forth every few steps (the model card: a "step"
# every 0.15 s), which is not walking and would only game the stepping score.
FIXED = {"exchange_requires_airborne": True}


def search_space(cfg: ModelConfig) -> list[Var]:
    """One variable per open choice, from the documented ranges in the model file."""
    out = []
    for name, oc in cfg.open_choices.items():
        if name in FIXED:
            continue
        if oc.choices is not None:
            out.append(Var(name, "choice", choices=tuple(oc.choices)))
        elif name in _PAIR_CHOICES:
            out.append(Var(name, "pair", oc.range[0], oc.range[1]))
        elif name in _NULLABLE_CHOICES:
            out.append(Var(name, "optional", oc.range[0], oc.range[1]))
        else:
            out.append(Var(name, "float", oc.range[0], oc.range[1]))
    return out


def dimension(space: list[Var]) -> int:
    return sum({"float": 1, "choice": 1, "optional": 2, "pair": 3}[v.kind] for v in space)


def decode(space: list[Var], x: np.ndarray) -> dict:
    """Open-choice values from a point of the unit cube."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    vals = {}
    i = 0
    for v in space:
        if v.kind == "float":
            vals[v.name] = float(v.lo + x[i] * (v.hi - v.lo))
            i += 1
        elif v.kind == "choice":
            k = min(int(x[i] * len(v.choices)), len(v.choices) - 1)
            vals[v.name] = v.choices[k]
            i += 1
        elif v.kind == "optional":
            vals[v.name] = None if x[i] < 0.5 else float(v.lo + x[i + 1] * (v.hi - v.lo))
            i += 2
        else:  # pair: on/off, low, high (sorted)
            if x[i] < 0.5:
                vals[v.name] = None
            else:
                a, b = sorted((v.lo + x[i + 1] * (v.hi - v.lo), v.lo + x[i + 2] * (v.hi - v.lo)))
                vals[v.name] = [float(a), float(b)]
            i += 3
    return vals


def encode(space: list[Var], vals: dict) -> np.ndarray:
    """The unit-cube point of a set of open-choice values (the starting point)."""
    x = []
    for v in space:
        val = vals[v.name]
        if v.kind == "float":
            x.append((val - v.lo) / (v.hi - v.lo) if v.hi > v.lo else 0.5)
        elif v.kind == "choice":
            x.append((v.choices.index(val) + 0.5) / len(v.choices))
        elif v.kind == "optional":
            x += [0.25, 0.5] if val is None else [0.75, (val - v.lo) / (v.hi - v.lo)]
        else:
            if val is None:
                x += [0.25, 0.4, 0.6]
            else:
                x += [0.75, (val[0] - v.lo) / (v.hi - v.lo), (val[1] - v.lo) / (v.hi - v.lo)]
    return np.clip(np.array(x, dtype=float), 0.0, 1.0)


# ------------------------------------------------------------------------------ scoring

#: wall-clock budget of one case-walk in a search [s] (a run over it ends as a simulator
#: failure, so that no candidate can hang the search); the walks run at >= 1x real time
WALK_WALL_BUDGET_S = 240.0


def evaluate_case(cfg: ModelConfig, case: int, horizon_s: float,
                  wall_budget_s: float | None = WALK_WALL_BUDGET_S) -> dict:
    """Walk one case for ``horizon_s``; the raw figures the score is built from.
    ``simulator``: True when the simulator ended the run (its reason in ``reason``);
    ``settle_s``: when the step times settled (:func:`biped_control.walk.settle_time`), or None;
    ``cycle_s``: when the section states settled onto the cycle by the criterion of
    ``biped analyze`` (:func:`biped_control.cycle.section_transient`), or None, and
    ``cycle_excess``: where they did not, how far the failing coordinate strays (in units of
    its cycle size; the criterion allows 0.1)."""
    from .cycle import section_transient
    from .walk import settle_time
    model = model_from_config(cfg)
    loop = ClosedLoop(model, control_params(cfg, case=case), duration_ns=int(horizon_s * 1e9))
    res = loop.run(wall_budget_s=wall_budget_s)
    p = res.plant
    log = res.log
    T = p.t_ns * 1e-9
    head_above = float(np.mean(log[:, L_HEADZ] - log[:, L_WAISTZ])) if len(log) else 0.0
    pel = np.asarray(p.support_positions)
    forward_steps = int(np.sum(np.diff(pel) > 0.05)) if len(pel) > 1 else 0
    sim = p.fallen is not None and p.fallen.simulator
    sec = section_transient(exchanges=res.exchanges, log=log, dt_ns=p.dt_ns)
    return {"case": case, "time_s": T, "fell": p.robot_fell, "simulator": sim,
            "reason": None if p.fallen is None else ("simulator: " if sim else "") + p.fallen.reason.split(":")[0],
            "steps": p.steps, "forward_steps": forward_steps,
            "progress_m": float(pel[-1] - pel[0]) if len(pel) else 0.0,
            "head_above_waist_m": head_above, "settle_s": settle_time(res),
            "cycle_s": sec.time_s, "cycle_excess": sec.settling.excess}


#: what ``--cycle-criterion`` names: the result key of the time the walk settled
CYCLE_CRITERIA = {"steps": "settle_s", "section": "cycle_s"}


def case_score(r: dict, horizon_s: float, cycle_weight: float = 0.0, cycle_criterion: str = "steps") -> float:
    """In [0, 4]: 0.5 survival + 1.5 stepping + 1.5 progress + 0.5 posture, each term in
    [0, 1] and the last three weighted by survival, so that standing still on one leg
    (the model card's first failure) scores at most 1 and walking forward scores more.

    survival: fraction of the horizon before a fall; stepping: forward steps (support
    exchanges that put the new support at least 5 cm ahead), up to one per 0.6 s; progress: forward progress up to 0.2 m/s of the
    horizon (the walking goal of 6 m in 30 s), backward progress counts zero;
    posture: the head at least 0.5 m above the waist on average.

    ``cycle_weight`` > 0 (``biped search --cycle-weight``) adds that weight times the fraction
    of the horizon walked after the walk settled, so that walks which settle onto a cycle
    score more: the score's maximum is then 4 + cycle_weight.  ``cycle_criterion`` says
    settled how: ``steps``, the step times (``settle_s``); ``section``, the section states by
    the transient criterion ``biped analyze`` applies to the bag (``cycle_s``), the stricter
    one.  Still walking only, no number of Table II.
    """
    surv = min(r["time_s"] / horizon_s, 1.0)
    stepping = min(r.get("forward_steps", 0) / (horizon_s / 0.6), 1.0)
    prog = min(max(r["progress_m"], 0.0) / (0.2 * horizon_s), 1.0)
    posture = min(max(r["head_above_waist_m"], 0.0) / 0.5, 1.0)
    settled = 0.0
    t_settle = r.get(CYCLE_CRITERIA[cycle_criterion])
    if cycle_weight and t_settle is not None:
        settled = min(max(r["time_s"] - t_settle, 0.0) / horizon_s, 1.0)
    return (0.5 * surv + 1.5 * stepping * surv + 1.5 * prog * surv + 0.5 * posture * surv
            + cycle_weight * settled * surv)


def _evaluate(job):
    cfg_path, vals, cases, horizon = job
    cfg = with_choices(load_model(cfg_path), **vals, **FIXED)
    out = []
    for c in cases:
        try:
            out.append(evaluate_case(cfg, c, horizon))
        except ConfigError as exc:  # e.g. an initial posture with the free foot below the floor
            out.append({"case": c, "time_s": 0.0, "fell": False, "simulator": False,
                        "reason": f"invalid: {exc}", "steps": 0,
                        "forward_steps": 0, "progress_m": 0.0, "head_above_waist_m": 0.0})
        except Exception as exc:  # a candidate that crashes the plant scores zero, with the reason kept
            out.append({"case": c, "time_s": 0.0, "fell": False, "simulator": True,
                        "reason": f"simulator: error: {exc}", "steps": 0,
                        "forward_steps": 0, "progress_m": 0.0, "head_above_waist_m": 0.0})
    return out


# ------------------------------------------------------------------------------ the search

def write_config(path: Path, base_path: str | None, vals: dict, *, note: str) -> None:
    """A complete model file: the base file with the open choices replaced."""
    src = Path(base_path) if base_path else DEFAULT_MODEL_PATH
    data = yaml.safe_load(src.read_text())
    for k, v in {**vals, **FIXED}.items():
        data["open_choices"][k]["value"] = v
    text = f"# {note}\n" + yaml.safe_dump(data, sort_keys=False)
    load_model_text_check(text)
    path.write_text(text)


def load_model_text_check(text: str) -> None:
    from biped_sim.config import parse_model
    parse_model(yaml.safe_load(text), source="<search result>")


def parse_horizons(text: str) -> list[tuple[float, int | None]]:
    """``"10:300,20:600,30"``: horizon 10 s up to evaluation 300, 20 s up to 600, then 30 s.
    A single number is one horizon for the whole search.  Raises ValueError."""
    out = []
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise ValueError(f"no horizon in {text!r}")
    for i, part in enumerate(parts):
        h, _, until = part.partition(":")
        hv = float(h)
        if not hv > 0:
            raise ValueError(f"a horizon must be positive, got {h!r}")
        if until:
            uv = int(until)
            if uv < 1 or (out and out[-1][1] is not None and uv <= out[-1][1]):
                raise ValueError(f"evaluation counts must increase, got {until!r}")
        elif i != len(parts) - 1:
            raise ValueError(f"only the last horizon may omit its ':evaluations', got {part!r}")
        out.append((hv, int(until) if until else None))
    return out


def horizon_at(schedule: list[tuple[float, int | None]], n_eval: int) -> float:
    """The horizon [s] for the next evaluation after ``n_eval`` done."""
    for h, until in schedule:
        if until is None or n_eval < until:
            return h
    return schedule[-1][0]


def run_search(*, out: Path, budget: int, jobs: int, seed: int = 1, horizon_s=8.0,
               cases=(1, 2, 3, 4, 5), config: str | None = None, resume: bool = False, popsize: int | None = None,
               sigma0: float = 0.25, cycle_weight: float = 0.0, cycle_criterion: str = "steps",
               progress=print) -> dict:
    """CMA-ES over the open choices.  ``horizon_s``: seconds, or a schedule (see
    :func:`parse_horizons`) that lengthens the horizon as the search goes, so that long walks
    are what it learns from; the best is kept per horizon and ``best_config.yaml`` is the best
    at the longest horizon reached.  Simulator failures are counted, never hidden.
    ``cycle_weight``, ``cycle_criterion``: the score's cycle term (:func:`case_score`)."""
    import cma

    if cycle_criterion not in CYCLE_CRITERIA:
        raise ValueError(f"cycle_criterion must be one of {sorted(CYCLE_CRITERIA)}, got {cycle_criterion!r}")

    schedule = parse_horizons(horizon_s) if isinstance(horizon_s, str) else (
        list(horizon_s) if isinstance(horizon_s, (list, tuple)) else [(float(horizon_s), None)])

    out.mkdir(parents=True, exist_ok=True)
    cfg = load_model(config)
    space = search_space(cfg)
    state_path = out / "search_state.pkl"
    trace_path = out / "trace.csv"
    if resume and state_path.exists():
        with open(state_path, "rb") as fh:
            st = pickle.load(fh)
        es, n_eval, best = st["es"], st["n_eval"], st["best"]
        sim_failures, walks = st.get("sim_failures", 0), st.get("walks", 0)
        progress(f"resuming after {n_eval} evaluations (best score {best['score']:.3f})")
    else:
        x0 = encode(space, {v.name: cfg.choice(v.name) for v in space})
        opts = {"seed": seed, "bounds": [0.0, 1.0], "verbose": -9}
        if popsize:
            opts["popsize"] = popsize
        es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
        n_eval, best = 0, {"score": -1.0}
        sim_failures, walks = 0, 0
        with open(trace_path, "w", newline="") as fh:
            csv.writer(fh).writerow(["eval", "horizon_s", "score"] + [f"case{c}_{k}" for c in cases
                                                          for k in ("time", "steps", "progress", "reason", "settle",
                                                                             "cycle")]
                                    + ["values"])
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        while n_eval < budget:
            horizon = horizon_at(schedule, n_eval)
            if best.get("horizon_s", horizon) != horizon:
                best = {"score": -1.0, "previous": best}     # scores of another horizon do not compare
            X = es.ask()
            cands = [decode(space, x) for x in X]
            jobs_ = [(config, v, list(cases), horizon) for v in cands]
            results = list(pool.map(_evaluate, jobs_))
            scores = [sum(case_score(r, horizon, cycle_weight, cycle_criterion) for r in rs) / len(cases)
                      for rs in results]
            es.tell(X, [-s for s in scores])   # cma minimises
            with open(trace_path, "a", newline="") as fh:
                w = csv.writer(fh)
                for v, rs, s in zip(cands, results, scores):
                    n_eval += 1
                    walks += len(rs)
                    sim_failures += sum(1 for r in rs if r.get("simulator"))
                    w.writerow([n_eval, horizon, f"{s:.4f}"] + [x for r in rs for x in
                               (f"{r['time_s']:.2f}", r["steps"], f"{r['progress_m']:.2f}", r["reason"],
                                "" if r.get("settle_s") is None else f"{r['settle_s']:.2f}",
                                "" if r.get("cycle_s") is None else f"{r['cycle_s']:.2f}")]
                               + [json.dumps(v)])
                    if s > best["score"]:
                        best = {"score": s, "values": v, "results": rs, "eval": n_eval, "horizon_s": horizon,
                                "previous": best.get("previous")}
            with open(state_path, "wb") as fh:
                pickle.dump({"es": es, "n_eval": n_eval, "best": best, "sim_failures": sim_failures,
                             "walks": walks}, fh)
            write_config(out / "best_config.yaml", config, best["values"],
                         note=f"biped search: best of {n_eval} evaluations, score {best['score']:.3f} "
                              f"(horizon {horizon} s, cases {list(cases)})")
            (out / "best.json").write_text(json.dumps(dict(best, simulator_failures=sim_failures, walks=walks),
                                                      indent=2) + "\n")
            progress(f"{n_eval}/{budget} evaluations (horizon {horizon:g} s), best score {best['score']:.3f} "
                     f"(max {4 + cycle_weight:g}), simulator failures {sim_failures} of {walks} walks, "
                     f"{time.perf_counter() - t0:.0f} s")
    plot_trace(trace_path, out / "score.png")
    return best


def plot_trace(trace_path: Path, png: Path) -> None:
    from .plots import pyplot
    plt = pyplot()
    with open(trace_path) as fh:
        rows = list(csv.DictReader(fh))
    s = np.array([float(r["score"]) for r in rows])
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(np.arange(1, len(s) + 1), s, ".", ms=3, label="candidate")
    ax.plot(np.arange(1, len(s) + 1), np.maximum.accumulate(s), "-", label="best so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("score")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
