"""``biped robustness``: how much vision quality Visual Lifting walking tolerates.

One walk of a paper case per cell of a grid of pixel noise x latency (x frame rate), with
the simulated head camera (``VisionSettings(mode='camera', ...)``, in-process closed loop:
bit-identical to the node graph), plus the ideal-vision reference run.  Per cell: whether it
survived the horizon without a fall ("success"), when and how it fell, steps, forward
progress, step length, mean absolute power, and the estimator's error statistics and lost
frames.  Writes ``robustness.csv``, ``robustness.md`` (one table per frame rate),
``robustness.json`` and heat maps ``robustness_<metric>.png``.

A cell's outcome is a single deterministic run (seeded noise); with a chaotic gait a
neighbouring cell can differ a lot, so ``--seeds N`` runs N noise seeds per cell and
reports the fraction that survived and the means.
"""

from __future__ import annotations

import csv
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from biped_vision.simulated import VisionSettings

from .walk import WalkSpec, run_walk

METRICS = (("survival_s", "survival time [s]"), ("forward_progress_m", "forward progress [m]"),
           ("average_power_abs_w", "mean |power| [W]"))

COLUMNS = ("frame_rate_hz", "pixel_noise_px", "latency_s", "runs", "survived", "success_rate", "survival_s",
           "fall_reason", "steps", "forward_progress_m", "step_length_m", "average_power_abs_w",
           "lost_frame_fraction", "position_error_rms_m", "nees_mean")


def _one(job) -> dict:
    spec, = job
    summary, _ = run_walk(spec)
    v = summary.get("vision") or {}
    rms = v.get("position_error_rms_m")
    frames = v.get("frames") or 0
    return {"fell": summary["fell"], "fall_time_s": summary["fall_time_s"], "fall_reason": summary["fall_reason"],
            "survival_s": summary["simulated_time_s"], "steps": summary["steps"],
            "forward_progress_m": summary["forward_progress_m"], "step_length_m": summary["step_length_m"],
            "average_power_abs_w": summary["average_power_abs_w"],
            "lost_frame_fraction": (v.get("lost_frames", 0) / frames) if frames else None,
            "position_error_rms_m": float(np.linalg.norm(rms)) if rms else None,
            "nees_mean": v.get("nees_mean")}


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def _cell(runs: list[dict]) -> dict:
    survived = sum(not r["fell"] for r in runs)
    reasons = sorted({r["fall_reason"] for r in runs if r["fell"]})
    out = {"runs": len(runs), "survived": survived, "success_rate": survived / len(runs),
           "fall_reason": "; ".join(reasons) if reasons else None}
    for k in ("survival_s", "steps", "forward_progress_m", "step_length_m", "average_power_abs_w",
              "lost_frame_fraction", "position_error_rms_m", "nees_mean"):
        out[k] = _mean([r[k] for r in runs])
    return out


def run_study(*, case: int, duration_s: float, noises, latencies, frame_rates, policy: str, target: str,
              seeds: int, jobs: int, config=None, progress=None) -> dict:
    """Run the grid; returns {"reference": ideal cell, "cells": [cell dicts], "settings": ...}."""
    base = WalkSpec(case=case, duration_s=duration_s, config=config)
    grid = [(fr, px, lat) for fr in frame_rates for px in noises for lat in latencies]
    specs = [replace(base, vision=VisionSettings(mode="camera", pixel_noise_px=px, frame_rate_hz=fr, latency_s=lat,
                                                  policy=policy, target=target, seed=s))
             for fr, px, lat in grid for s in range(seeds)]
    work = [(base,)] + [(s,) for s in specs]
    results = []
    if jobs <= 1:
        for i, w in enumerate(work):
            results.append(_one(w))
            if progress:
                progress(i + 1, len(work))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for i, r in enumerate(ex.map(_one, work)):
                results.append(r)
                if progress:
                    progress(i + 1, len(work))
    ref = dict(_cell([results[0]]), frame_rate_hz=None, pixel_noise_px=None, latency_s=None)
    cells = []
    for g, (fr, px, lat) in enumerate(grid):
        runs = results[1 + g * seeds: 1 + (g + 1) * seeds]
        cells.append(dict(_cell(runs), frame_rate_hz=fr, pixel_noise_px=px, latency_s=lat))
    return {"settings": {"case": case, "duration_s": duration_s, "policy": policy, "target": target,
                         "seeds": seeds, "noises_px": list(noises), "latencies_s": list(latencies),
                         "frame_rates_hz": list(frame_rates)},
            "reference": ref, "cells": cells}


def _cell_at(study: dict, fr, px, lat) -> dict:
    return next(c for c in study["cells"] if c["frame_rate_hz"] == fr and c["pixel_noise_px"] == px
                and c["latency_s"] == lat)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def write_study(out: Path, study: dict) -> list[str]:
    """robustness.csv / .md / .json and the heat maps under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(study, indent=2) + "\n")
    with open(out / "robustness.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("vision",) + COLUMNS)
        w.writerow(("ideal",) + tuple(study["reference"].get(k) for k in COLUMNS))
        for c in study["cells"]:
            w.writerow(("camera",) + tuple(c.get(k) for k in COLUMNS))
    s = study["settings"]
    ref = study["reference"]
    lines = [f"Case {s['case']}, {s['duration_s']:g} s horizon, policy `{s['policy']}`, target `{s['target']}`, "
             f"{s['seeds']} noise seed(s) per cell.",
             "",
             f"Ideal vision (reference): {'survived' if ref['survived'] else 'fell'}; survival "
             f"{_fmt(ref['survival_s'])} s, {_fmt(ref['steps'])} steps, forward progress "
             f"{_fmt(ref['forward_progress_m'])} m, mean |power| {_fmt(ref['average_power_abs_w'])} W"
             + (f" ({ref['fall_reason']})" if ref["fall_reason"] else "") + "."]
    for fr in s["frame_rates_hz"]:
        lines += ["", f"**{fr:g} Hz** - cell: survived/runs, survival time [s], steps, forward progress [m], "
                      "mean |power| [W]", "",
                  "| latency [s] \\ noise [px] | " + " | ".join(f"{px:g}" for px in s["noises_px"]) + " |",
                  "|---|" + "---|" * len(s["noises_px"])]
        for lat in s["latencies_s"]:
            row = []
            for px in s["noises_px"]:
                c = _cell_at(study, fr, px, lat)
                row.append(f"{c['survived']}/{c['runs']}, {_fmt(c['survival_s'])} s, {_fmt(c['steps'])}, "
                           f"{_fmt(c['forward_progress_m'])} m, {_fmt(c['average_power_abs_w'])} W")
            lines.append(f"| {lat:g} | " + " | ".join(row) + " |")
    falls = sorted({c["fall_reason"] for c in study["cells"] if c["fall_reason"]})
    lines += ["", "Fall reasons seen: " + ("; ".join(falls) if falls else "none") + "."]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    files = ["robustness.json", "robustness.csv", "robustness.md"]
    files += heat_maps(out, study)
    return files


def heat_maps(out: Path, study: dict) -> list[str]:
    """One PNG per metric: a heat map (latency x noise) per frame rate, the ideal reference
    value in the title, each cell annotated with its value and survived/runs."""
    from .plots import pyplot

    plt = pyplot()
    s = study["settings"]
    noises, lats, frs = s["noises_px"], s["latencies_s"], s["frame_rates_hz"]
    files = []
    for key, label in METRICS:
        fig, axes = plt.subplots(1, len(frs), figsize=(1.2 + 1.1 * len(noises) * len(frs), 1.4 + 0.55 * len(lats)),
                                 squeeze=False)
        vals = [c[key] for c in study["cells"] if c[key] is not None]
        ref = study["reference"][key]
        lo = min(vals + ([ref] if ref is not None else [])) if vals else 0.0
        hi = max(vals + ([ref] if ref is not None else [])) if vals else 1.0
        if key == "survival_s":
            lo, hi = 0.0, s["duration_s"]
        im = None
        for ax, fr in zip(axes[0], frs):
            Z = np.full((len(lats), len(noises)), np.nan)
            for i, lat in enumerate(lats):
                for j, px in enumerate(noises):
                    c = _cell_at(study, fr, px, lat)
                    v = c[key]
                    Z[i, j] = math.nan if v is None else v
                    ax.text(j, i, f"{_fmt(v)}\n{c['survived']}/{c['runs']}", ha="center", va="center", fontsize=7,
                            color="white" if (v is not None and hi > lo and (v - lo) / (hi - lo) < 0.45) else "black")
            im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi if hi > lo else lo + 1)
            ax.set_xticks(range(len(noises)), [f"{v:g}" for v in noises])
            ax.set_yticks(range(len(lats)), [f"{v * 1e3:g}" for v in lats])
            ax.set_xlabel("pixel noise [px]")
            ax.set_ylabel("latency [ms]")
            ax.set_title(f"{fr:g} Hz", fontsize=9)
        fig.colorbar(im, ax=list(axes[0]), shrink=0.9, label=label)
        fig.suptitle(f"case {s['case']}, {s['policy']}, target {s['target']}: {label} "
                     f"(ideal vision: {_fmt(ref)})", fontsize=9)
        name = f"robustness_{key}.png"
        fig.savefig(out / name, dpi=110, bbox_inches="tight")
        plt.close(fig)
        files.append(name)
    return files
