"""``biped analyze BAG`` and ``biped compare DIR_OR_BAG...`` (registered into vla_biped.cli).

Exit status: 0 done; 1 the input is not a usable bag (a path that does not exist, not a bag,
needed topics missing, nothing readable); 2 usage (bad arguments, an output directory that
cannot be written); 3 an incomplete bag: a truncated or damaged file, a split file that is
missing, messages out of order or twice: what could be used was analysed and written, and a
warning names what was not.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from vla_biped.commands import command

EXIT_BAD_INPUT = 1
EXIT_USAGE = 2
EXIT_TRUNCATED = 3


def _fail(msg: str, code: int = EXIT_USAGE) -> int:
    print(f"biped: error: {msg}", file=sys.stderr)
    return code


def _writable_dir(path) -> Path | None:
    """The output directory, created, or None when it cannot be written (the walk's check)."""
    from vla_biped.cli_walk import UsageError, _writable_dir as check
    try:
        return check(str(path))
    except UsageError:
        return None


def _run_name(path: Path) -> str:
    """A run's name from its bag path: the bag directory's (or .mcap's) name, or the run
    directory's when the bag is the ``bag`` of a walk output directory."""
    p = path.resolve()
    name = p.stem if p.is_file() else p.name
    if p.is_file() and p.parent.joinpath("metadata.yaml").exists():
        p = p.parent
        name = p.name
    if name == "bag" and p.parent.name:
        name = p.parent.name
    return name


def _model_choice(bag: Path, args):
    """The model for the bag's kinematics: --config, else the bag's own, else the installed
    one (:func:`~vla_biped.analysis.bag_model.model_for_bag`)."""
    from .bag_model import model_for_bag
    return model_for_bag(bag, getattr(args, "config", None))


def _stability_line(stab: dict) -> str:
    """One line on the cycle: the stride map's multipliers, the transient, spread, symmetry."""
    sym = stab.get("symmetric")
    sym_txt = "" if sym is None else (
        "; symmetric gait (mirrored: period 1" + (
            f", step-map |mu|max {stab['mirrored']['map']['max_modulus']:.3f}"
            if (stab.get("mirrored") or {}).get("map") else "") + ")"
        if sym else f"; asymmetric gait (fixed points {stab['asymmetry']['distance']:.3g} cycle sizes apart "
                    f"after mirroring, most in {stab['asymmetry']['largest']})")
    if stab.get("max_multiplier_modulus") is not None:
        how = ("" if (stab.get("floquet") or {}).get("map") != "mirrored" else
               " (from the mirrored step map, |mu|max^2: too few states per side for the stride map)")
        return (f"cycle: transient {stab['transient_steps']} step(s) ({stab['transient_time_s']:.2f} s), "
                f"max |Floquet multiplier| {stab['max_multiplier_modulus']:.3f} over a stride{how} "
                f"({'stable' if stab['stable'] else 'unstable'}), spread {stab['spread']:.3g}{sym_txt}")
    extra = (f"transient {stab['transient_steps']} step(s) ({stab['transient_time_s']:.2f} s); "
             if stab.get("transient_steps") is not None else "")
    return f"cycle: {extra}no Floquet estimate: {stab.get('reason')}{sym_txt}"


def _summary_line(s: dict) -> str:
    state = (f"fell at {s['fall_time_s']:.3f} s ({s['fall_reason']})" if s["fell"]
             else ("interrupted" if s["interrupted"] else "walked"))
    case = "-" if s["case"] is None else s["case"]
    eta = s["energy_utilization"]
    return (f"case {case}: {state}; {s['simulated_time_s']:.3f} s, {s['steps']} steps, "
            f"{s['forward_progress_m']:.3f} m, step {s['step_length_m']:.3f} m, {s['velocity_mps']:.3f} m/s, "
            f"E_in {s['input_energy_j']:.1f} J, eta {'-' if eta is None else f'{eta:.3f}'}")


def incomplete_warnings(rep) -> list:
    """One warning per thing the bag holds and the analysis could not use (none: complete)."""
    r = rep.read
    out = []
    if r.truncated:
        cut = "incomplete" if r.stopped_in in r.missing_files else "truncated"
        out.append(f"{rep.path} is {cut}: {r.stop_reason}; analysed what could be read: "
                   f"{len(rep.log)} periods up to t = {rep.t_end_ns * 1e-9:.4f} s "
                   f"({r.chunks} whole chunk(s), {r.bytes_read} of {r.file_bytes} bytes)")
    out += [f"{rep.path}: {p}" for p in r.problems]
    return out


def progress_printer(stream=None, *, min_bytes: int = 8 << 20):
    """A replay progress callback: percentage of the bag read and simulated time reached
    (only for bags of at least ``min_bytes``), on ``stream`` (default: the stderr of the call)."""
    stream = sys.stderr if stream is None else stream
    tty = stream.isatty()
    state = {'last': -1.0}

    def cb(done: int, total: int, t_ns: Optional[int]):
        if total < min_bytes:
            return
        pct = 100.0 * done / total if total else 100.0
        if not tty and pct - state['last'] < 20 and pct < 100:
            return
        state['last'] = pct
        t = '' if t_ns is None else f', t = {t_ns * 1e-9:7.2f} s'
        msg = f'  reading bag: {pct:5.1f} % ({done / 1e6:.1f} / {total / 1e6:.1f} MB){t}'
        stream.write(('\r' + msg + ('\n' if pct >= 100 else '')) if tty else msg + '\n')
        stream.flush()
    return cb


# --------------------------------------------------------------------------- analyze


def _analyze_args(p):
    p.add_argument("bag", help="a bag directory (metadata.yaml + .mcap) or a bare .mcap file")
    p.add_argument("--out", help="output directory (default runs/analyze/<run name>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


@command("analyze", "evaluate a recorded bag: the walk summary, cycle stability (Floquet) and plots",
         _analyze_args)
def cmd_analyze(args) -> int:
    from .replay import BagError, replay
    from .report import write_report

    bag = Path(args.bag)
    if not bag.exists():
        return _fail(f"{args.bag}: no such file or directory (not a bag)", EXIT_BAD_INPUT)
    out_path = args.out or str(Path("runs") / "analyze" / _run_name(bag))
    out = _writable_dir(out_path)
    if out is None:
        return _fail(f"--out {out_path!r} cannot be written")
    t0 = time.perf_counter()
    try:
        choice = _model_choice(bag, args)
        model = choice.model
        rep = replay(bag, model, progress=None if args.quiet else progress_printer())
    except BagError as exc:
        return _fail(str(exc), EXIT_BAD_INPUT)
    if choice.note:
        rep.notes.insert(0, choice.note)
    t_read = time.perf_counter() - t0
    res = write_report(out, rep, plots_on=not args.no_plots, model=model, model_choice=choice)
    wall = time.perf_counter() - t0
    print(_summary_line(res["summary"]))
    print(_stability_line(res["stability"]))
    for note in rep.notes:
        print(f"biped: note: {note}", file=sys.stderr)
    print(f"model for the kinematics: {choice.source}", file=sys.stderr)
    print(f"read {len(rep.log)} periods ({rep.t_end_ns * 1e-9:.2f} s simulated, "
          f"{rep.read.file_bytes / 1e6:.1f} MB) in {t_read:.2f} s; wrote {', '.join(res['files'])} in {out} "
          f"({wall:.2f} s in all)", file=sys.stderr)
    warnings = incomplete_warnings(rep)
    for w in warnings:
        print(f"biped: warning: {w}", file=sys.stderr)
    return EXIT_TRUNCATED if warnings else 0


# --------------------------------------------------------------------------- compare


def _compare_args(p):
    p.add_argument("inputs", nargs="+", metavar="DIR_OR_BAG",
                   help="analysis or walk output directories (summary.json) or bags")
    p.add_argument("--out", default="runs/compare", help="output directory (default runs/compare)")
    p.add_argument("--labels", help="comma-separated run labels (default: the directory names)")
    p.add_argument("--no-plots", action="store_true", help="skip the overlay plots")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _is_bag(p: Path) -> bool:
    if p.is_file():
        with open(p, "rb") as fh:
            return fh.read(8) == b"\x89MCAP0\r\n"
    return (p / "metadata.yaml").exists() or any(p.glob("*.mcap"))


def _from_bag(p: Path, config, quiet: bool, notes: list):
    from .bag_model import model_for_bag
    from .replay import replay
    from .report import cycle_stability, series_of, summary_of

    choice = model_for_bag(p, config)
    if choice.note:
        notes.append(f"{p}: {choice.note}")
    rep = replay(p, choice.model, progress=None if quiet else progress_printer())
    return summary_of(rep), cycle_stability(rep, choice.model), series_of(rep.log, rep.dt_ns), rep


def load_run(p: Path, config=None, *, quiet: bool = True) -> dict:
    """One compared run: {'summary', 'stability', 'series' (or None), 'split', 'notes',
    'warnings' (what an incomplete bag could not give)}.  A bag is analysed with the model
    file it carries, or ``config`` where given."""
    from .replay import BagError
    from .report import split_time

    notes = []
    if p.is_dir() and (p / "summary.json").exists():
        try:
            summary = json.loads((p / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            raise BagError(f"{p / 'summary.json'}: not a summary ({exc})") from None
        stab = None
        if (p / "stability.json").exists():
            stab = json.loads((p / "stability.json").read_text())
        series = None
        if (p / "series.npz").exists():
            with np.load(p / "series.npz") as z:
                series = z["log"]
        if (series is None or stab is None) and (p / "bag").exists() and _is_bag(p / "bag"):
            _s, stab2, series2, _rep = _from_bag(p / "bag", config, quiet, notes)
            stab = stab if stab is not None else stab2
            series = series if series is not None else series2
        if series is None:
            notes.append(f"{p}: no series.npz and no bag: left out of the overlays")
        stab = stab or {}
        return {"summary": summary, "stability": stab, "series": series,
                "split": split_time(stab, summary), "notes": notes, "warnings": []}
    if _is_bag(p):
        summary, stab, series, rep = _from_bag(p, config, quiet, notes)
        return {"summary": summary, "stability": stab, "series": series,
                "split": split_time(stab, summary), "notes": notes + list(rep.notes),
                "warnings": incomplete_warnings(rep)}
    raise BagError(f"{p}: neither a run directory (summary.json) nor a bag")


@command("compare", "compare runs (bags or analysis/walk directories): Table II style table and overlays",
         _compare_args)
def cmd_compare(args) -> int:
    from biped_control import plots

    from .replay import BagError
    from .report import phase_overlay, write_table

    paths = [Path(x) for x in args.inputs]
    for p in paths:
        if not p.exists():
            return _fail(f"{p}: no such file or directory (not a bag)", EXIT_BAD_INPUT)
    labels = None
    if args.labels:
        labels = [s.strip() for s in args.labels.split(",")]
        if len(labels) != len(paths):
            return _fail(f"--labels gives {len(labels)} label(s) for {len(paths)} input(s)")
    else:
        labels = [_run_name(p) for p in paths]
        seen = {}
        for i, lab in enumerate(labels):
            if lab in seen:
                labels[i] = f"{lab} ({i + 1})"
            seen[lab] = i
    out = _writable_dir(args.out)
    if out is None:
        return _fail(f"--out {args.out!r} cannot be written")
    runs = []
    for p, lab in zip(paths, labels):
        try:
            runs.append(load_run(p, getattr(args, "config", None), quiet=args.quiet))
        except BagError as exc:
            return _fail(str(exc), EXIT_BAD_INPUT)
    rows = []
    for lab, r in zip(labels, runs):
        st = r["stability"] or {}
        rows.append(dict(r["summary"], run=lab, **{k: st.get(k) for k in (
            "transient_steps", "transient_time_s", "max_multiplier_modulus", "spread", "symmetric")}))
    files = write_table(out, rows)
    with_series = [(lab, r) for lab, r in zip(labels, runs) if r["series"] is not None and len(r["series"])]
    if not args.no_plots and with_series:
        plots.power([r["series"] for _, r in with_series], out / "power_overlay.png",
                    labels=[lab for lab, _ in with_series])
        phase_overlay([r["series"] for _, r in with_series], [lab for lab, _ in with_series],
                      out / "phase_overlay.png",
                      splits=[math.nan if r["split"] is None else r["split"] for _, r in with_series])
        files += ["power_overlay.png", "phase_overlay.png"]
    sys.stdout.write((out / "table.md").read_text())
    for r in runs:
        for n in r["notes"]:
            print(f"biped: note: {n}", file=sys.stderr)
    print(f"compared {len(runs)} run(s); wrote {', '.join(files)} in {out}", file=sys.stderr)
    warnings = [w for r in runs for w in r["warnings"]]
    for w in warnings:
        print(f"biped: warning: {w}", file=sys.stderr)
    return EXIT_TRUNCATED if warnings else 0


# ----------------------------------------------------------------------------- bench


def _synthetic_bag_writer():
    """``synthesize_bag`` of the source tree's test support, or None (an installed package)."""
    import importlib.util

    f = Path(__file__).resolve().parents[2] / "test" / "support" / "synthetic_bag.py"
    if not f.is_file():
        return None
    spec = importlib.util.spec_from_file_location("_vla_biped_synthetic_bag", f)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.synthesize_bag


def _register_bench():
    from vla_biped import bench

    @bench.figure("analysis")
    def _analysis(model, quick: bool) -> dict:
        """Replay + summary + cycle stability of a synthetic bag of every topic at the stack's
        rates (2 s quick, else 30 s = 150k periods); no plots.  The bag writer is test support
        (test/support/synthetic_bag.py): the figure needs the source tree."""
        from .replay import replay
        from .report import cycle_stability, summary_of

        synthesize_bag = _synthetic_bag_writer()
        if synthesize_bag is None:
            return {"analysis_wall_s": None, "analysis_note": "needs the source tree (test/support)"}

        dur = 2.0 if quick else 30.0
        with tempfile.TemporaryDirectory(prefix="vla_biped_analysis_") as tmp:
            bag = Path(tmp) / "bag"
            t0 = time.perf_counter()
            synthesize_bag(bag, duration_s=dur, step_time_s=0.5, model=model)
            t_write = time.perf_counter() - t0
            size = sum(f.stat().st_size for f in bag.iterdir())
            replay(bag, model)          # warm (imports, typestore)
            t0 = time.perf_counter()
            rep = replay(bag, model)
            summary_of(rep)
            cycle_stability(rep, model)
            wall = time.perf_counter() - t0
        return {"analysis_bag_s": dur, "analysis_bag_mb": round(size / 1e6, 1),
                "analysis_periods": int(len(rep.log)), "analysis_wall_s": round(wall, 3),
                "analysis_periods_per_s": round(len(rep.log) / wall), "analysis_synth_write_s": round(t_write, 1)}


_register_bench()
