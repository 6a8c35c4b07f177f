"""One walking run, as the CLI and the sweep run it: closed loop, summary, files."""

from __future__ import annotations

import csv
import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from biped_sim.config import ModelConfig, load_model
from biped_sim.model import model_from_config
from biped_vision.simulated import VisionSettings

from . import plots
from .loop import ClosedLoop, LoopResult
from .params import control_params
from .summary import gait_timeline, step_table, summarize


@dataclass
class WalkSpec:
    """What to run: a paper case or explicit gains, for ``duration_s`` seconds."""
    case: int | None = 4
    kpz: float | None = None
    d: float | None = None
    duration_s: float = 30.0
    config: str | None = None
    vision: VisionSettings = field(default_factory=VisionSettings)


class _StopFlag:
    """Ctrl-C / SIGTERM end the run at the next chunk; the partial results are still written."""

    def __init__(self):
        self.stop = False
        self.on_stop = None         # called at a Ctrl-C too (a bag writer cuts its bag there)
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:      # not the main thread
                pass
        return self

    def _handler(self, signum, frame):
        if self.stop:               # a second Ctrl-C: give up at once
            raise KeyboardInterrupt
        self.stop = True
        if self.on_stop is not None:
            self.on_stop()

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run_walk(spec: WalkSpec, *, cfg: ModelConfig | None = None, progress=None, stop_requested=None,
             trace: bool = False, book_every: int = 500, on_loop=None):
    """Run the closed loop; returns (summary dict, LoopResult).  ``trace``: keep what the node
    graph would publish (``LoopResult.trace``, energy books every ``book_every`` periods), for
    ``vla_biped.nodes.loop_bag``; ``on_loop(loop)``: called with the ``ClosedLoop`` just before
    it runs (a bag writer that follows it starts there)."""
    cfg = cfg if cfg is not None else load_model(spec.config)
    model = model_from_config(cfg)
    params = control_params(cfg, case=spec.case, kpz=spec.kpz, d=spec.d)
    # one period first, so that loading (or, after an install, compiling) the kernels is
    # not counted in the run's wall time and real-time factor
    warm = ClosedLoop(model, params, duration_ns=cfg.sampling_time_ns, vision=spec.vision)
    warm.run()
    warm.load_exchange_kernels()
    loop = ClosedLoop(model, params, duration_ns=int(round(spec.duration_s * 1e9)), vision=spec.vision,
                      trace=trace, book_every=book_every)
    if on_loop is not None:
        on_loop(loop)
    t0 = time.perf_counter()
    res: LoopResult = loop.run(progress=progress, stop_requested=stop_requested)
    wall = time.perf_counter() - t0
    summary = summarize(res.plant, res.log, case=spec.case, kpz=params.kp[2], d=params.d,
                        duration_s=spec.duration_s, wall_time_s=wall, interrupted=res.interrupted)
    summary["vision"] = res.vision if res.vision is not None else spec.vision.as_dict()
    return summary, res


def settle_time(res: LoopResult, *, window_steps: int = 4, tol: float = 0.05) -> float | None:
    """When the walk settles into a cycle: the first support exchange after which the
    step times of ``window_steps`` consecutive steps stay within ``tol`` (relative) of
    their mean for the rest of the run.  None if it never settles (or < 2 windows)."""
    rows = step_table(res.plant)
    if len(rows) < 2 * window_steps:
        return None
    st = [r["step_time_s"] for r in rows]
    for i in range(len(st) - window_steps):
        ok = True
        for j in range(i, len(st) - window_steps + 1):
            w = st[j:j + window_steps]
            m = sum(w) / len(w)
            if max(abs(x - m) for x in w) > tol * m:
                ok = False
                break
        if ok:
            return rows[i]["time_s"]
    return None


def write_run_tables(out: Path, log, step_rows, events) -> None:
    """gait_timeline.txt, steps.csv and events.csv of a run (a walk, or a bag's replay)."""
    with open(out / "gait_timeline.txt", "w") as fh:
        for t, name in gait_timeline(log):
            fh.write(f"{t:10.4f}  {name}\n")
    with open(out / "steps.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["step", "time_s", "step_time_s", "step_length_m"])
        w.writeheader()
        w.writerows(step_rows)
    with open(out / "events.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_ns", "kind", "side", "detail"])
        for e in events:
            w.writerow([e.t_ns, e.kind, e.side, e.detail])


def write_outputs(out: Path, summary: dict, res: LoopResult, *, plots_on: bool = True) -> list[str]:
    """summary.json, gait_timeline.txt, steps.csv, events.csv and the plots under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = step_table(res.plant)
    split = settle_time(res)
    summary = dict(summary, settle_time_s=split)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_run_tables(out, res.log, rows, res.plant.events)
    files = ["summary.json", "gait_timeline.txt", "steps.csv", "events.csv"]
    if plots_on:
        files += plots.write_run_plots(out, res.log, rows, split_t=split, model=res.plant.model)
    return files


def one_line(summary: dict) -> str:
    s = summary
    if s.get("simulator_failure"):
        state = f"SIMULATOR FAILURE at {s['simulated_time_s']:.2f} s ({s['simulator_failure']}; not a result)"
    elif s["fell"]:
        state = f"FELL at {s['fall_time_s']:.2f} s ({s['fall_reason']})"
    else:
        state = "interrupted" if s["interrupted"] else "no fall"
    return (f"case {s['case']} (Kp_z={s['kpz']:g}, D={s['d']:g}): {state}; {s['simulated_time_s']:.2f} s, "
            f"{s['steps']} steps, {s['forward_progress_m']:.2f} m, step {s['step_length_m']:.3f} m, "
            f"{s['velocity_mps']:.3f} m/s, E_in {s['input_energy_j']:.0f} J, eta {s['energy_utilization'] or 0:.3f}, "
            f"RTF {s['real_time_factor'] or 0:.1f}x")


def progress_printer(duration_s: float, stream=sys.stderr):
    """A progress callback: simulated time, real-time factor."""
    t_start = time.perf_counter()
    tty = stream.isatty()
    last = [0.0]

    def cb(t_ns: int):
        t = t_ns * 1e-9
        wall = time.perf_counter() - t_start
        if not tty and t - last[0] < 5.0 and t < duration_s:
            return
        last[0] = t
        rtf = t / wall if wall > 0 else 0.0
        msg = f"  t = {t:6.2f} / {duration_s:.2f} s   real-time factor {rtf:5.1f}x"
        stream.write(("\r" + msg) if tty else (msg + "\n"))
        stream.flush()
    return cb
