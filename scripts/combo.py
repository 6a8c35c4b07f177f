"""Walk named combinations of open choices on the paper cases (a screening tool for docs/search.md).

    python scripts/combo.py HORIZON_S combos.json out.csv [base_config.yaml] [cases]

combos.json: {"name": {"open_choice": value, ...}, ...}; each combination is applied on top of
the base model file (default config/model.yaml) and walked on every case (default 1,2,3,4,5)
for HORIZON_S simulated seconds, two processes at a time.  One CSV row per combination and case:
time before the run ended, support exchanges, forward progress, the ending, when the step times
settled (``biped_control.walk.settle_time``; empty if they never did), when the section states
settled by the criterion of ``biped analyze`` (``cycle_s``, ``biped_control.cycle.section_transient``)
and, where they did not, how far the failing coordinate strays in units of its cycle size
(``cycle_excess``; the criterion allows 0.1).
"""
from __future__ import annotations

import csv
import json
import sys
from concurrent.futures import ProcessPoolExecutor

from biped_control.search import _evaluate


def main(argv) -> int:
    horizon, combos_path, out = float(argv[1]), argv[2], argv[3]
    base = argv[4] if len(argv) > 4 and argv[4] != "-" else None
    cases = [int(c) for c in argv[5].split(",")] if len(argv) > 5 else [1, 2, 3, 4, 5]
    combos = json.loads(open(combos_path).read())
    jobs = [(base, vals, [c], horizon) for vals in combos.values() for c in cases]
    names = [name for name in combos for _ in cases]
    with open(out, "w", newline="") as fh, ProcessPoolExecutor(max_workers=2) as pool:
        w = csv.writer(fh)
        w.writerow(["combo", "case", "time_s", "steps", "progress_m", "reason", "settle_s", "cycle_s", "cycle_excess",
                    "values"])
        for name, (job, rs) in zip(names, zip(jobs, pool.map(_evaluate, jobs))):
            r = rs[0]
            settle = "" if r.get("settle_s") is None else f"{r['settle_s']:.2f}"
            cyc = "" if r.get("cycle_s") is None else f"{r['cycle_s']:.2f}"
            exc = "" if r.get("cycle_excess") is None else f"{r['cycle_excess']:.2f}"
            row = [name, r["case"], f"{r['time_s']:.2f}", r["steps"], f"{r['progress_m']:.2f}", r["reason"],
                   settle, cyc, exc, json.dumps(job[1])]
            w.writerow(row)
            fh.flush()
            print(*row[:9], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
