"""Benchmarks behind ``biped bench``: named figures, each a ratio against a baseline run
in the same process where one exists.  Never used as timed assertions in tests."""

from __future__ import annotations

import platform
import time
from typing import Callable

import numpy as np

from biped_sim import kernel as K
from biped_sim.model import Model


def _best_of(fn: Callable[[], float], repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def dynamics_step_us(model: Model, *, n_steps: int = 20000, repeats: int = 3) -> float:
    """Microseconds per production dynamics step (M, h + g, solve, RK4 integrate; 4 stages),
    stepped inside the compiled kernel, surface-contact locks (16 free coordinates)."""
    tree = model.tree()
    kt, ws = K.pack(tree), K.workspace(tree.n)
    free = np.arange(2, tree.n, dtype=np.int64)
    tau = np.zeros(tree.n)
    books = np.zeros(2)
    K.rk4_run(kt, np.zeros(tree.n), np.zeros(tree.n), tau, free, 1.0, 2e-4, 10, ws, books)  # compile

    def once():
        q = np.random.default_rng(0).normal(size=tree.n) * 0.05
        qd = np.zeros(tree.n)
        t0 = time.perf_counter()
        done = K.rk4_run(kt, q, qd, tau, free, 1.0, 2e-4, n_steps, ws, books)
        return (time.perf_counter() - t0) / max(done, 1) * 1e6
    return _best_of(once, repeats)


def dynamics_step_python_us(model: Model, *, n_steps: int = 5000, repeats: int = 3) -> float:
    """The same step driven from Python one call at a time (Dynamics.step), like Pinocchio's."""
    from biped_sim.dynamics import LOCK_SURFACE, Dynamics
    d = Dynamics(model.tree())
    tau = np.zeros(18)

    def once():
        q = np.random.default_rng(0).normal(size=18) * 0.05
        qd = np.zeros(18)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            r = d.step(q=q, qd=qd, tau=tau, dt=2e-4, locked=LOCK_SURFACE)
            q, qd = r.q, r.qd
        return (time.perf_counter() - t0) / n_steps * 1e6
    return _best_of(once, repeats)


def reference_step_us(model: Model, *, n_steps: int = 20000, repeats: int = 3) -> float | None:
    """Pinocchio's Python-driven step (crba + nonLinearEffects + solve + integrate) on the
    same model from its URDF; None when Pinocchio is not installed."""
    try:
        from biped_sim.pinocchio_ref import time_pinocchio_step
    except ImportError:
        return None
    return _best_of(lambda: time_pinocchio_step(model, n_steps=n_steps), repeats)


FIGURES: dict[str, Callable[..., dict]] = {}


def figure(name: str):
    """Register a benchmark group; later issues add theirs (walk, graph, vision)."""
    def deco(fn):
        FIGURES[name] = fn
        return fn
    return deco


@figure("dynamics")
def _dynamics(model: Model, quick: bool) -> dict:
    n = 5000 if quick else 20000
    ours = dynamics_step_us(model, n_steps=n)
    ref = reference_step_us(model, n_steps=n // 2)
    out = {
        "dynamics_step_us": round(ours, 3),
        "dynamics_step_python_us": round(dynamics_step_python_us(model, n_steps=n // 4), 3),
        "reference_step_us": None if ref is None else round(ref, 3),
        "dynamics_step_ratio": None if ref is None else round(ours / ref, 4),
        "walk_30s_dynamics_only_s": round(ours * 150_000 * 1e-6, 3),
    }
    return out


def machine() -> dict:
    import os
    return {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count()}


def run_all(model: Model, *, only: list[str] | None = None, quick: bool = False, progress=None) -> dict:
    out: dict = {}
    for name, fn in FIGURES.items():
        if only and name not in only:
            continue
        if progress:
            progress(f"bench: {name} ...")
        out.update(fn(model, quick))
    out["machine"] = machine()
    return out


def hybrid_step_us(model: Model, *, n_steps: int = 5000, repeats: int = 3) -> dict:
    """Microseconds per hybrid step (contact solve at every RK4 stage, force checks,
    event detection and location, integration) stepped inside compiled code, over the
    first 0.25 s of the standing robot with zero torque (its free toe touches down and
    slips: a contact phase), next to the core dynamics step of the same run."""
    from biped_sim import contact as C
    from biped_sim.plant import Plant
    import numba as nb

    @nb.njit(cache=False)
    def loop(kt, geo, hs, tau, dt, sc, n):
        done = 0
        for _ in range(n):
            sc.evn[0] = 0
            code, used = C.advance(kt, geo, hs, tau, dt, sc)
            if code != C.R_DONE:
                break
            done += 1
        return done

    def once():
        p = Plant(model)
        tau = np.zeros(18)
        hs, sc = p.kernel_buffers()
        args = (p.kt, p.geo, hs, tau, 2e-4, sc)
        t0 = time.perf_counter()
        done = loop(*args, n_steps)
        return (time.perf_counter() - t0) / max(done, 1) * 1e6
    once()  # compile
    return _best_of(once, repeats)


@figure("hybrid")
def _hybrid(model: Model, quick: bool) -> dict:
    h = hybrid_step_us(model, n_steps=1250)
    core = dynamics_step_us(model, n_steps=5000 if quick else 20000)
    return {"hybrid_step_us": round(h, 3), "hybrid_core_step_us": round(core, 3),
            "hybrid_step_ratio": round(h / core, 3)}


def _with_integrator(cfg, integrator: str):
    import dataclasses
    return dataclasses.replace(cfg, integrator=integrator)


def _integrators(cfg) -> list[str]:
    """The model's integrator first, then RK4 (the baseline) when it is another one."""
    return [cfg.integrator] + (["rk4"] if cfg.integrator != "rk4" else [])


def _suffix(cfg, integrator: str) -> str:
    return "" if integrator == cfg.integrator else f"_{integrator}"


#: walks of case 4 behind walk_real_time_factor (their median; all of them, sorted, in
#: walk_real_time_factor_runs)
WALK_REPEATS = 3


def _walk_figures(s: dict, res) -> dict:
    """One walk's figures: its real-time factor, whether it fell, and what a period costs:
    its wall time and the step's work (contact solves and event-function evaluations per
    period, biped_sim.plant.Plant.integrator_stats)."""
    periods = max(res.plant.t_ns // res.plant.dt_ns, 1)
    work = res.plant.integrator_stats()
    return {"walk_real_time_factor": round(s["real_time_factor"], 3), "walk_fell": s["fell"],
            "walk_us_per_period": round(s["wall_time_s"] / periods * 1e6, 2),
            "walk_contact_solves_per_period": round(work["contact_solves"] / periods, 3),
            "walk_event_evaluations_per_period": round(work["event_evaluations"] / periods, 3)}


@figure("walk")
def _walk(model: Model, quick: bool) -> dict:
    """The closed-loop walk of case 4 (controller at every sampling period, warm kernels;
    the median of :data:`WALK_REPEATS` walks),
    the five-case sweep with two processes, and the search's evaluations per minute (five
    cases, 10 s horizon, two processes): for the model's integrator and, measured in the
    same command beside it, RK4 (keys ending ``_rk4``)."""
    import tempfile
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from biped_control.search import _evaluate
    from vla_biped.cli_walk import sweep
    from biped_control.walk import WalkSpec, run_walk
    dur = 5.0 if quick else 30.0
    horizon = 2.0 if quick else 10.0
    out: dict = {"walk_simulated_s": dur, "sweep_duration_s": dur, "search_horizon_s": horizon,
                 "integrator": model.config.integrator}
    for integ in _integrators(model.config):
        cfg = _with_integrator(model.config, integ)
        sfx = _suffix(model.config, integ)
        run_walk(WalkSpec(case=4, duration_s=0.05), cfg=cfg)  # compile / load the cache
        # the median of WALK_REPEATS walks: this machine's speed changes by a third for
        # seconds to minutes at a time, and one 30 s walk lasts under two seconds
        runs = sorted((_walk_figures(*run_walk(WalkSpec(case=4, duration_s=dur), cfg=cfg))
                       for _ in range(WALK_REPEATS)), key=lambda f: f["walk_real_time_factor"])
        for k, v in runs[len(runs) // 2].items():
            out[f"{k}{sfx}"] = v
        out[f"walk_real_time_factor_runs{sfx}"] = [f["walk_real_time_factor"] for f in runs]
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "model.yaml"
            from biped_sim.model_text import model_yaml
            path.write_text(model_yaml(cfg))
            t0 = time.perf_counter()
            sweep([1, 2, 3, 4, 5], jobs=2, duration_s=dur, config=str(path), out=Path(d) / "sweep", plots_on=False)
            out[f"sweep_wall_s{sfx}"] = round(time.perf_counter() - t0, 3)
            n_eval = 2
            with ProcessPoolExecutor(max_workers=2) as pool:
                list(pool.map(_evaluate, [(str(path), {}, [4], 0.01)] * 2))   # workers load the kernels
                t0 = time.perf_counter()
                list(pool.map(_evaluate, [(str(path), {}, [1, 2, 3, 4, 5], horizon)] * n_eval))
                out[f"search_evals_per_min{sfx}"] = round(n_eval / (time.perf_counter() - t0) * 60.0, 2)
    return out


def _timed_process(argv: list[str], env: dict) -> float:
    import subprocess
    import sys
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "vla_biped", *argv], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"bench: biped {' '.join(argv)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return wall


@figure("start")
def _start(model: Model, quick: bool) -> dict:
    """What a newcomer waits for, each in a new process with its own numba cache folder:
    ``compile_s``, ``biped warmup`` with an empty cache (what the README's set-up spends
    compiling); ``cold_start_s``, the first ``biped walk --duration 1`` after it (the
    cache the set-up filled); ``cold_start_empty_cache_s``, the same walk with an empty
    cache (no set-up warm-up)."""
    import os
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        cfg_args = [] if model.config.source == "<memory>" else ["--config", model.config.source]
        walk = [*cfg_args, "walk", "--duration", "1", "--no-plots", "--out", os.path.join(d, "walk")]
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(d, "cache"))
        out = {"compile_s": round(_timed_process([*cfg_args, "warmup"], env), 2),
               "cold_start_s": round(_timed_process(walk, env), 2)}
        if not quick:
            env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(d, "cache_empty"))
            out["cold_start_empty_cache_s"] = round(_timed_process(walk, env), 2)
    return out


@figure("vision")
def _vision(model: Model, quick: bool) -> dict:
    """One camera head-pose estimate (16 target points, 0.5 px noise, warm start)."""
    try:
        from biped_vision.estimator import time_estimate_us
    except ImportError:
        return {"vision_estimate_us": None}
    us = time_estimate_us(500 if quick else 2000)
    # at a 100 Hz frame rate one estimate per 50 sampling periods: its share of a step
    out = {"vision_estimate_us": round(us, 3), "vision_us_per_step_at_100hz": round(us / 50, 3)}
    # the whole cost of camera vision in the closed loop (estimator, the stops of the
    # compiled loop at every capture and release, Python per frame): the in-process walk's
    # real-time factor with the camera against ideal vision, same case and duration
    from biped_control.walk import WalkSpec, run_walk
    from biped_vision.simulated import VisionSettings

    dur = 1.0 if quick else 4.0
    rtf = {}
    for name, v in (("ideal", VisionSettings()), ("camera", VisionSettings(mode="camera", target="overhead"))):
        s, _ = run_walk(WalkSpec(case=4, duration_s=dur, vision=v), cfg=model.config)   # loading not timed
        rtf[name] = s["real_time_factor"]
    out.update(walk_camera_real_time_factor=round(rtf["camera"], 3),
               walk_ideal_real_time_factor=round(rtf["ideal"], 3),
               walk_camera_speed_ratio=round(rtf["camera"] / rtf["ideal"], 3))
    return out


@figure("graph")
def _graph(model: Model, quick: bool) -> dict:
    """The full node graph with recording on the embedded runtime, next to the in-process loop."""
    from .nodes.graph import graph_bench
    from .nodes.loop_bag import loop_bag_real_time_factor
    out = graph_bench(model, quick)
    # what biped walk does with its bag, on the same case and duration
    out["walk_with_bag_real_time_factor"] = round(
        loop_bag_real_time_factor(model, out["graph_duration_s"]), 3)
    return out
