"""The ``biped`` command line: ``biped urdf``, ``biped bench``, ``biped run`` and the rest.

Every argument is validated before any work starts; a bad one prints one line
(``biped: error: ...``) and exits with status 2.  Errors the core raises on purpose
(:class:`~biped_sim.errors.BipedSimError`) are reported the same way, never as a
traceback.
"""

from __future__ import annotations

import argparse
import json
import sys

from biped_sim.errors import BipedSimError

from .commands import COMMANDS, command


def _err(msg: str) -> int:
    print(f"biped: error: {msg}", file=sys.stderr)
    return 2


def _load(args):
    from biped_sim.model import load
    return load(getattr(args, "config", None))


# --------------------------------------------------------------------------- urdf

def _urdf_args(p):
    p.add_argument("--root", choices=["pelvis", "left_foot", "right_foot"], default="pelvis",
                   help="pelvis (for robot_state_publisher/RViz/Foxglove) or a supporting foot")
    p.add_argument("--pivot", choices=["toe", "heel"], default="toe", help="support-foot pivot of q1")
    p.add_argument("-o", "--output", help="write to this file instead of stdout")


@command("urdf", "print the URDF of the model", _urdf_args)
def cmd_urdf(args) -> int:
    from biped_sim.urdf import urdf_string
    model = _load(args)
    text = urdf_string(model, root=None if args.root == "pelvis" else args.root, pivot=args.pivot)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0



# --------------------------------------------------------------------------- bench

def _bench_args(p):
    p.add_argument("--json", action="store_true", help="print one JSON object of named figures")
    p.add_argument("--only", help="comma-separated groups (" + ", ".join(_bench_groups()) + ")")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")


def _bench_groups():
    from . import bench
    _import_extensions()
    return list(bench.FIGURES)


@command("bench", "benchmark the dynamics (and the walk, node graph, vision where built)", _bench_args)
def cmd_bench(args) -> int:
    from . import bench
    groups = _bench_groups()
    only = None
    if args.only:
        only = [g.strip() for g in args.only.split(",") if g.strip()]
        bad = [g for g in only if g not in groups]
        if bad:
            return _err(f"--only: unknown group(s) {bad}; known: {groups}")
    model = _load(args)
    res = bench.run_all(model, only=only, quick=args.quick,
                        progress=None if args.json else (lambda m: print(m, file=sys.stderr)))
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:32s} {v}")
    return 0



# --------------------------------------------------------------------------- entry point

def _import_extensions():
    """Import the modules that register further subcommands and benchmark groups (after
    this module's own, so that ``biped --help`` lists them in this order); a missing one
    is an error."""
    from . import cli_walk  # noqa: F401
    from . import cli_nodes  # noqa: F401
    from .analysis import cli  # noqa: F401


def build_parser() -> argparse.ArgumentParser:
    _import_extensions()
    parser = argparse.ArgumentParser(prog="biped", description="vla_biped: the Visual Lifting humanoid of "
                                     "Shen et al., Newton-Euler dynamics with contact, as a ROS 2 stack.")
    parser.add_argument("--config", help="model file (default: the package's config/model.yaml)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (fn, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.add_argument("--config", default=argparse.SUPPRESS, help="model file (default: config/model.yaml)")
        fn.add_args(sp)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return COMMANDS[args.command][0](args) or 0
    except BipedSimError as exc:
        return _err(str(exc))
    except KeyboardInterrupt:
        print("biped: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
