"""``biped walk``, ``biped sweep`` and ``biped run`` (registered into vla_biped.cli)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .commands import command
from biped_sim.config import load_model

from biped_vision.errors import VisionConfigError
from biped_vision.simulated import POLICIES, TARGETS, VisionSettings

from biped_control.walk import WalkSpec, _StopFlag, one_line, progress_printer, run_walk, write_outputs

TABLE_COLUMNS = (("case", "case"), ("kpz", "Kp_z"), ("d", "D"), ("steps", "steps"),
                 ("step_length_m", "step length [m]"), ("velocity_mps", "velocity [m/s]"),
                 ("average_power_abs_w", "average power abs [W]"), ("average_power_signed_w", "average power [W]"),
                 ("input_energy_j", "input energy [J]"), ("mechanical_energy_j", "mechanical energy [J]"),
                 ("energy_utilization", "energy utilization"), ("fell", "fell"), ("fall_time_s", "fall time [s]"))


class UsageError(Exception):
    pass


def _writable_dir(path: str) -> Path:
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"--out {path!r} cannot be written: {exc.strerror or exc}") from None
    return p


def _spec(args, cfg) -> WalkSpec:
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be positive, got {args.duration!r}")
    explicit = args.kpz is not None or args.d is not None
    if explicit and args.case is not None:
        raise UsageError("give either --case or --kpz/--d, not both")
    if explicit and (args.kpz is None or args.d is None):
        raise UsageError("--kpz and --d go together")
    if explicit and (args.kpz < 0 or args.d < 0):
        raise UsageError(f"gains must not be negative, got --kpz {args.kpz!r} --d {args.d!r}")
    case = None if explicit else (args.case if args.case is not None else 4)
    if case is not None and case not in cfg.cases:
        raise UsageError(f"unknown case {case!r}; the paper has cases {sorted(cfg.cases)}")
    return WalkSpec(case=case, kpz=args.kpz, d=args.d, duration_s=args.duration or 30.0,
                    config=getattr(args, "config", None), vision=_vision(args, cfg))


_CAMERA_FLAGS = (("pixel_noise", "--pixel-noise"), ("frame_rate", "--frame-rate"), ("latency", "--latency"),
                 ("vision_policy", "--vision-policy"), ("vision_target", "--vision-target"),
                 ("vision_seed", "--vision-seed"))


def _vision_args(p):
    d = VisionSettings()
    p.add_argument("--vision", choices=("ideal", "camera"), default="ideal",
                   help="head-pose measurement: ideal (the true pose, the paper) or camera (simulated head camera "
                        "+ model-based estimator)")
    p.add_argument("--pixel-noise", type=float, metavar="PX", help=f"camera: pixel noise sigma (default {d.pixel_noise_px})")
    p.add_argument("--frame-rate", type=float, metavar="HZ", help=f"camera: frames per second (default {d.frame_rate_hz:g})")
    p.add_argument("--latency", type=float, metavar="S", help=f"camera: image-to-estimate latency (default {d.latency_s})")
    p.add_argument("--vision-policy", choices=POLICIES, help="camera: hold the last estimate, or predict it with the "
                                                             f"encoders (default {d.policy})")
    p.add_argument("--vision-target", choices=TARGETS, help=f"camera: where the target is (default {d.target})")
    p.add_argument("--vision-seed", type=int, help="camera: seed of the pixel noise (default 0)")


def _vision(args, cfg) -> VisionSettings:
    mode = getattr(args, "vision", "ideal")
    given = [flag for attr, flag in _CAMERA_FLAGS if getattr(args, attr, None) is not None]
    if mode != "camera":
        if given:
            raise UsageError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} --vision camera")
        return VisionSettings()
    d = VisionSettings()
    pick = lambda attr, default: default if getattr(args, attr, None) is None else getattr(args, attr)
    v = VisionSettings(mode="camera", pixel_noise_px=pick("pixel_noise", d.pixel_noise_px),
                       frame_rate_hz=pick("frame_rate", d.frame_rate_hz), latency_s=pick("latency", d.latency_s),
                       policy=pick("vision_policy", d.policy), target=pick("vision_target", d.target),
                       seed=pick("vision_seed", d.seed))
    try:
        return v.validate(dt_ns=cfg.sampling_time_ns)
    except VisionConfigError as exc:
        flag = {"vision.pixel_noise_px": "--pixel-noise", "vision.frame_rate_hz": "--frame-rate",
                "vision.latency_s": "--latency", "vision.seed": "--vision-seed"}.get(exc.field, exc.field)
        raise UsageError(f"{flag}: {str(exc).split(': ', 1)[1]}") from None


def _walk_args(p):
    p.add_argument("--case", type=int, help="paper case 1-5 (default 4)")
    p.add_argument("--kpz", type=float, help="Visual Lifting gain Kp_z [N/m] (with --d)")
    p.add_argument("--d", type=float, help="feedforward gain D (with --kpz)")
    p.add_argument("--duration", type=float, help="simulated seconds (default 30)")
    p.add_argument("--out", default="runs/walk", help="output directory (default runs/walk)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-bag", action="store_true", help="no bag: the compiled loop and the report only")
    p.add_argument("--graph", action="store_true",
                   help="run the ROS 2 node graph in process (embedded runtime: plant, controller, vision, "
                        "robot_state_publisher and recorder nodes exchanging messages) instead of the compiled "
                        "loop; the same results and the same bag, several times slower (camera vision always "
                        "runs the graph)")
    _vision_args(p)


def _fail(msg: str) -> int:
    print(f"biped: error: {msg}", file=sys.stderr)
    return 2


def _bag_progress(sim_s: float, stream=None):
    """A progress callback for the bag's writing: the state reached of ``sim_s`` seconds."""
    stream = stream if stream is not None else sys.stderr
    tty = stream.isatty()
    last = [-5.0]
    if not tty:
        last[0] = 0.0

    def cb(t_ns: int):
        t = t_ns * 1e-9
        if not tty and t - last[0] < 5.0:
            return
        last[0] = t
        msg = f"  writing the bag: t = {t:6.2f} / {sim_s:.2f} s"
        stream.write(("\r" + msg) if tty else (msg + "\n"))
        stream.flush()
    return cb


@command("walk", "run a closed-loop walk (Visual Lifting + feedforward) and write its report", _walk_args)
def cmd_walk(args) -> int:
    cfg = load_model(getattr(args, "config", None))
    if args.no_bag and args.graph:
        return _fail("--graph records a bag: it does not go with --no-bag")
    try:
        spec = _spec(args, cfg)
        out = _writable_dir(args.out)
    except UsageError as exc:
        return _fail(str(exc))
    v = spec.vision
    vis = ("ideal vision" if not v.camera else
           f"camera vision ({v.pixel_noise_px:g} px, {v.frame_rate_hz:g} Hz, {v.latency_s:g} s, {v.policy}, "
           f"target {v.target})")
    print(f"walking: case {spec.case if spec.case is not None else '-'}, {spec.duration_s:g} s, {vis} -> {out}",
          file=sys.stderr)
    bag = None
    with _StopFlag() as flag:
        if args.no_bag:
            summary, res = run_walk(spec, cfg=cfg, progress=progress_printer(spec.duration_s),
                                    stop_requested=lambda: flag.stop)
        elif args.graph or v.camera:
            # the ROS 2 node graph on the embedded runtime, every topic recorded to out/bag
            from vla_biped.nodes.graph import walk_graph
            summary, res = walk_graph(spec, cfg=cfg, out_dir=out, progress=progress_printer(spec.duration_s),
                                      stop_requested=lambda: flag.stop, handle_signals=False)
            bag = res.bag
        else:
            # the compiled loop, and the messages the node graph would have sent, written by a
            # thread that follows it (vla_biped.nodes.loop_bag)
            from vla_biped.nodes.loop_bag import walk_with_bag
            bag = out / "bag"
            t0 = time.perf_counter()
            summary, res, follower = walk_with_bag(spec, cfg=cfg, bag_path=bag,
                                                   progress=progress_printer(spec.duration_s),
                                                   stop_requested=lambda: flag.stop)
            if sys.stderr.isatty():
                print(file=sys.stderr)
            # what is left of the bag is written now (a Ctrl-C cuts it there; the report is
            # still written)
            follower.progress = _bag_progress(res.plant.t_ns * 1e-9)
            flag.stop = False
            flag.on_stop = follower.cut
            try:
                lb = follower.finish(res)
            except KeyboardInterrupt:      # a second Ctrl-C: the bag as far as it got
                follower.cut()
                follower.finish(res)
                raise
            counts = lb.message_counts
            print(f"bag: {sum(counts.values())} messages on {len(counts)} topics, {time.perf_counter() - t0:.1f} s "
                  "with the run", file=sys.stderr)
            if lb.cut_at_ns is not None:
                note = (f"the bag was cut at t = {lb.cut_at_ns * 1e-9:.4f} s (Ctrl-C while it was written); "
                        "the report covers the whole run")
                summary.setdefault("notes", []).append(note)
                print(f"note: {note}", file=sys.stderr)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    files = write_outputs(out, summary, res, plots_on=not args.no_plots)
    if bag is not None:
        files.append(f"bag ({bag})")
    print(one_line(summary))
    print(f"wrote {', '.join(files)} in {out}", file=sys.stderr)
    return 0


def _sweep_args(p):
    p.add_argument("--cases", default="1,2,3,4,5", help="comma-separated cases (default 1,2,3,4,5)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes")
    p.add_argument("--duration", type=float, help="simulated seconds per case (default 30)")
    p.add_argument("--out", default="runs/sweep", help="output directory (default runs/sweep)")
    p.add_argument("--no-plots", action="store_true", help="skip per-case plots")
    _vision_args(p)


def _sweep_one(job):
    case, duration, config, out, plots_on, vision = job
    spec = WalkSpec(case=case, duration_s=duration, config=config, vision=vision)
    summary, res = run_walk(spec)
    write_outputs(Path(out) / f"case{case}", summary, res, plots_on=plots_on)
    return summary


def sweep(cases, *, jobs: int, duration_s: float, config, out: Path, plots_on: bool = True,
          vision: VisionSettings | None = None) -> list[dict]:
    work = [(c, duration_s, config, str(out), plots_on, vision or VisionSettings()) for c in cases]
    if jobs <= 1:
        return [_sweep_one(w) for w in work]
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        return list(ex.map(_sweep_one, work))


def _cell(v) -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else ("yes" if v else "no")
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_table(out: Path, rows: list[dict], columns=TABLE_COLUMNS) -> list[str]:
    """table.md (Table II style, pipes escaped) and table.csv of ``rows`` over ``columns``
    ((key, header) pairs); used by ``biped sweep`` and ``biped compare``."""
    with open(out / "table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([k for k, _ in columns])
        for r in rows:
            w.writerow([r.get(k) for k, _ in columns])

    def esc(text):
        return str(text).replace("|", "\\|")
    lines = ["| " + " | ".join(esc(h) for _, h in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(esc(_cell(r.get(k))) for k, _ in columns) + " |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    return ["table.md", "table.csv"]


@command("sweep", "run several paper cases in parallel and write the Table II style table", _sweep_args)
def cmd_sweep(args) -> int:
    cfg = load_model(getattr(args, "config", None))
    try:
        cases = [int(c) for c in args.cases.split(",") if c.strip()]
    except ValueError:
        return _fail(f"--cases must be comma-separated integers, got {args.cases!r}")
    bad = [c for c in cases if c not in cfg.cases]
    if bad or not cases:
        return _fail(f"unknown case(s) {bad}; the paper has cases {sorted(cfg.cases)}")
    if args.jobs < 1:
        return _fail(f"--jobs must be at least 1, got {args.jobs}")
    if args.duration is not None and not args.duration > 0:
        return _fail(f"--duration must be positive, got {args.duration!r}")
    try:
        vision = _vision(args, cfg)
        out = _writable_dir(args.out)
    except UsageError as exc:
        return _fail(str(exc))
    t0 = time.perf_counter()
    rows = sweep(cases, jobs=args.jobs, duration_s=args.duration or 30.0, config=getattr(args, "config", None),
                 out=out, plots_on=not args.no_plots, vision=vision)
    wall = time.perf_counter() - t0
    write_table(out, rows)
    for r in rows:
        print(one_line(r))
    print(f"sweep of {len(rows)} cases in {wall:.1f} s wall; wrote {out / 'table.md'} and table.csv",
          file=sys.stderr)
    (out / "sweep.json").write_text(json.dumps({"wall_s": wall, "cases": cases}, indent=2) + "\n")
    return 0


def _floats(text: str, flag: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise UsageError(f"{flag} is empty")
    return vals


def _robustness_args(p):
    p.add_argument("--case", type=int, default=4, help="paper case (default 4)")
    p.add_argument("--duration", type=float, default=8.0, help="simulated seconds per run (default 8)")
    p.add_argument("--noise", default="0,0.5,1,2,4", help="pixel noise values [px] (default 0,0.5,1,2,4)")
    p.add_argument("--latency", default="0,0.01,0.02,0.05,0.1", help="latencies [s] (default 0,0.01,0.02,0.05,0.1)")
    p.add_argument("--frame-rate", default="100", help="frame rates [Hz] (default 100)")
    p.add_argument("--vision-policy", choices=POLICIES, default="hold", help="hold | predict (default hold)")
    p.add_argument("--vision-target", choices=TARGETS, default="ahead", help="ahead | overhead (default ahead)")
    p.add_argument("--seeds", type=int, default=1, help="noise seeds per cell (default 1)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes")
    p.add_argument("--out", default="runs/robustness", help="output directory (default runs/robustness)")


@command("robustness", "walking success, step length and power over a grid of vision noise, latency and frame rate",
         _robustness_args)
def cmd_robustness(args) -> int:
    from biped_control.robustness import run_study, write_study

    cfg = load_model(getattr(args, "config", None))
    try:
        if args.case not in cfg.cases:
            raise UsageError(f"unknown case {args.case!r}; the paper has cases {sorted(cfg.cases)}")
        if not args.duration > 0 or args.seeds < 1 or args.jobs < 1:
            raise UsageError(f"--duration, --seeds and --jobs must be positive, got {args.duration}, {args.seeds}, "
                             f"{args.jobs}")
        noises = _floats(args.noise, "--noise")
        lats = _floats(args.latency, "--latency")
        rates = _floats(args.frame_rate, "--frame-rate")
        for px in noises:
            for lat in lats:
                for fr in rates:
                    _vision(argparse.Namespace(vision="camera", pixel_noise=px, latency=lat, frame_rate=fr), cfg)
        out = _writable_dir(args.out)
    except UsageError as exc:
        return _fail(str(exc))
    t0 = time.perf_counter()

    def progress(i, n):
        el = time.perf_counter() - t0
        print(f"  run {i}/{n}, {el:.0f} s elapsed", file=sys.stderr)

    study = run_study(case=args.case, duration_s=args.duration, noises=noises, latencies=lats, frame_rates=rates,
                      policy=args.vision_policy, target=args.vision_target, seeds=args.seeds, jobs=args.jobs,
                      config=getattr(args, "config", None), progress=progress)
    study["wall_s"] = round(time.perf_counter() - t0, 2)
    files = write_study(out, study)
    ok = sum(c["survived"] for c in study["cells"])
    runs = sum(c["runs"] for c in study["cells"])
    print(f"robustness: {ok}/{runs} camera runs survived {args.duration:g} s (ideal vision: "
          f"{'survived' if study['reference']['survived'] else 'fell at %.2f s' % study['reference']['survival_s']}); "
          f"{study['wall_s']:.0f} s wall")
    print(f"wrote {', '.join(files)} in {out}", file=sys.stderr)
    return 0


def _run_args(p):
    p.add_argument("--out", default="runs/main", help="output directory (default runs/main)")
    p.add_argument("--duration", type=float, help="simulated seconds (default 30)")


@command("run", "the main job: the paper's case 4 walk for 30 s with its full report", _run_args)
def cmd_run(args) -> int:
    args.case, args.kpz, args.d, args.no_plots, args.no_bag, args.graph = 4, None, None, False, False, False
    return cmd_walk(args)


def _warmup_args(p):
    pass


def warmup(*, cfg) -> float:
    """Compile (or load from the cache) every kernel a walk, the node graph with its
    recorder and the camera vision use, by running each for a few sampling periods in a
    temporary folder.  Returns the wall time [s]."""
    import tempfile

    from vla_biped.nodes.graph import walk_graph
    t0 = time.perf_counter()
    dur = 2 * cfg.sampling_time_ns * 1e-9
    run_walk(WalkSpec(case=4, duration_s=dur), cfg=cfg)
    # the camera's first estimate is available one latency after the first frame
    run_walk(WalkSpec(case=4, duration_s=0.03, vision=VisionSettings(mode="camera")), cfg=cfg)
    with tempfile.TemporaryDirectory() as d:
        walk_graph(WalkSpec(case=4, duration_s=dur), cfg=cfg, out_dir=Path(d), handle_signals=False)
    # the rclpy plant's fast path (the embedded graph above does not take it)
    from biped_sim.model import model_from_config
    from vla_biped.nodes.plant_node import warm_up as warm_up_plant
    warm_up_plant(model_from_config(cfg))
    return time.perf_counter() - t0


@command("warmup", "compile the kernels into the on-disk cache (the set-up runs it, so that the first walk "
         "does not compile)", _warmup_args)
def cmd_warmup(args) -> int:
    cfg = load_model(getattr(args, "config", None))
    wall = warmup(cfg=cfg)
    print(f"kernels ready in {wall:.1f} s (cache {os.environ.get('NUMBA_CACHE_DIR', '-')})")
    return 0


def _search_args(p):
    p.add_argument("--budget", type=int, default=200, help="number of candidate evaluations (default 200)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes")
    p.add_argument("--out", default="runs/search", help="output directory (default runs/search)")
    p.add_argument("--resume", action="store_true", help="continue the search saved in --out")
    p.add_argument("--seed", type=int, default=1, help="optimiser seed (default 1)")
    p.add_argument("--horizon", default="8", help="simulated seconds per case and candidate (default 8), or a "
                   "schedule that lengthens it: '10:300,20:600,30' (10 s up to evaluation 300, 20 s up to 600, "
                   "then 30 s)")
    p.add_argument("--sigma", type=float, default=0.25, help="CMA-ES initial step in the unit cube (default 0.25)")
    p.add_argument("--cases", default="1,2,3,4,5", help="cases every candidate is scored on")
    p.add_argument("--popsize", type=int, help="CMA-ES population (default: cma's)")
    p.add_argument("--cycle-weight", type=float, default=0.0, metavar="W",
                   help="add W times the fraction of the horizon walked after the walk settled "
                        "(rewards walks that settle onto a cycle; default 0: walking only)")
    p.add_argument("--cycle-criterion", choices=("steps", "section"), default="steps",
                   help="settled how, for --cycle-weight: 'steps', the step times (default); 'section', the "
                        "state at the exchanges, by the transient criterion of biped analyze (stricter)")


@command("search", "search the model card's open choices (CMA-ES) for a configuration that walks", _search_args)
def cmd_search(args) -> int:
    from biped_control.search import run_search
    cfg = load_model(getattr(args, "config", None))
    try:
        cases = [int(c) for c in args.cases.split(",") if c.strip()]
    except ValueError:
        return _fail(f"--cases must be comma-separated integers, got {args.cases!r}")
    if not cases or any(c not in cfg.cases for c in cases):
        return _fail(f"unknown case(s) in {args.cases!r}; the paper has cases {sorted(cfg.cases)}")
    from biped_control.search import parse_horizons
    try:
        parse_horizons(args.horizon)
    except ValueError as exc:
        return _fail(f"--horizon: {exc}")
    if args.budget < 1 or args.jobs < 1:
        return _fail(f"--budget and --jobs must be positive, got {args.budget}, {args.jobs}")
    if not 0 < args.sigma <= 1:
        return _fail(f"--sigma must be in (0, 1], got {args.sigma}")
    if not (args.cycle_weight >= 0 and math.isfinite(args.cycle_weight)):
        return _fail(f"--cycle-weight must be a finite number >= 0, got {args.cycle_weight}")
    if args.popsize is not None and args.popsize < 2:
        return _fail(f"--popsize must be at least 2 (CMA-ES needs two candidates to rank), got {args.popsize}")
    try:
        out = _writable_dir(args.out)
    except UsageError as exc:
        return _fail(str(exc))
    if args.resume and not (out / "search_state.pkl").exists():
        return _fail(f"--resume: no saved search in {out}")
    best = run_search(out=out, budget=args.budget, jobs=args.jobs, seed=args.seed, horizon_s=args.horizon,
                      cases=cases, config=getattr(args, "config", None), resume=args.resume,
                      popsize=args.popsize, sigma0=args.sigma, cycle_weight=args.cycle_weight,
                      cycle_criterion=args.cycle_criterion, progress=lambda m: print(m, file=sys.stderr))
    print(f"best score {best['score']:.3f} of {4 + args.cycle_weight:g} after {best.get('eval')} evaluations; "
          f"config: {out / 'best_config.yaml'}")
    return 0
