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
    def loop(kt, geo, q, qd, tau, mode, fs, dt, ws, cw, fb, books, ev, evn, forces, n):
        done = 0
        for _ in range(n):
            evn[0] = 0
            code, used = C.advance(kt, geo, q, qd, tau, mode, fs, dt, ws, cw, fb, books, ev, evn, forces)
            if code != C.R_DONE:
                break
            done += 1
        return done

    def once():
        p = Plant(model)
        tau = np.zeros(18)
        b = p.kernel_buffers()
        args = (p.kt, p.geo, p.q, p.qd, tau, b.mode, b.fs, 2e-4, p.ws, p.cw, b.free_buf, b.books, b.ev, b.evn,
                b.forces)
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


@figure("walk")
def _walk(model: Model, quick: bool) -> dict:
    """The closed-loop walk of case 4 (controller at every sampling period) and the
    five-case sweep on the machine's cores."""
    import os
    import tempfile
    from pathlib import Path

    from vla_biped.cli_walk import sweep
    from biped_control.walk import WalkSpec, run_walk
    dur = 5.0 if quick else 30.0
    run_walk(WalkSpec(case=4, duration_s=0.05), cfg=model.config)  # compile / load the cache
    s, _ = run_walk(WalkSpec(case=4, duration_s=dur), cfg=model.config)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sweep([1, 2, 3, 4, 5], jobs=os.cpu_count() or 1, duration_s=dur, config=model.config.source
              if model.config.source != "<memory>" else None, out=Path(d), plots_on=False)
        sweep_wall = time.perf_counter() - t0
    return {"walk_real_time_factor": round(s["real_time_factor"], 3),
            "walk_simulated_s": round(s["simulated_time_s"], 3), "walk_fell": s["fell"],
            "sweep_wall_s": round(sweep_wall, 3), "sweep_duration_s": dur}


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
    return graph_bench(model, quick)
