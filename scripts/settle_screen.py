# usage: python scripts/settle_screen.py TRACE.csv OUT.csv N  (the N best candidates that kept all five cases up)
"""Candidates of a search trace walked 30 s on all five cases: fell, exchanges, progress,
settle_time_s (the summary's step-time criterion)."""
import csv, json, sys
from concurrent.futures import ProcessPoolExecutor
from biped_sim.config import load_model, with_choices
from biped_control.search import FIXED
from biped_control.walk import WalkSpec, run_walk, settle_time

def one(job):
    vals, case = job
    cfg = with_choices(load_model(None), **vals, **FIXED)
    s, res = run_walk(WalkSpec(case=case, duration_s=30.0), cfg=cfg)
    return case, s["fell"], s["steps"], round(s["forward_progress_m"], 2), settle_time(res)

rows = list(csv.DictReader(open(sys.argv[1])))
pick = [r for r in rows if all(r[f"case{c}_reason"] in ("None", "") for c in range(1, 6))]
pick.sort(key=lambda r: -float(r["score"]))
pick = pick[: int(sys.argv[3])]
jobs = [(json.loads(r["values"]), c) for r in pick for c in range(1, 6)]
with open(sys.argv[2], "w") as fh, ProcessPoolExecutor(2) as pool:
    for (r, res) in zip([r for r in pick for _ in range(5)], pool.map(one, jobs)):
        line = [r["eval"], *res]
        print(*line, flush=True)
        fh.write(",".join(str(x) for x in line) + "\n"); fh.flush()
