"""Walk the best candidates of a search trace 30 s on every case, with their settling times.

    python scripts/settle_screen.py TRACE.csv OUT.csv N

The N best-scored candidates of a ``biped search`` trace that kept all five cases up over
their horizon are walked 30 s on cases 1-5 by ``scripts/combo.py`` (one row per candidate and
case, named by the candidate's evaluation number, with combo.py's columns: ``settle_s`` when the step
times settled, ``cycle_s`` and ``cycle_excess`` the section criterion of ``biped analyze``).
"""
from __future__ import annotations

import csv
import json
import sys
import tempfile
from pathlib import Path

from combo import main as walk_combos


def main(argv) -> int:
    trace, out, n = argv[1], argv[2], int(argv[3])
    rows = list(csv.DictReader(open(trace)))
    up = [r for r in rows if all(r[f"case{c}_reason"] in ("None", "") for c in range(1, 6))]
    up.sort(key=lambda r: -float(r["score"]))
    combos = {f"eval{r['eval']}": json.loads(r["values"]) for r in up[:n]}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "candidates.json"
        path.write_text(json.dumps(combos))
        return walk_combos(["combo.py", "30", str(path), out])


if __name__ == "__main__":
    sys.exit(main(sys.argv))
