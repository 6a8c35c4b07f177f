"""End-to-end runs of the walk through the CLI, summaries, determinism, bad arguments."""

import json
import subprocess
import sys

import numpy as np
import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_control.summary import SUMMARY_FIELDS, gait_timeline
from biped_control.walk import WalkSpec, run_walk
from vla_biped.cli import main

WALL = ("wall_time_s", "real_time_factor")


def _strip(s):
    return {k: v for k, v in s.items() if k not in WALL}


def test_walk_writes_report_and_summary_fields(tmp_path, capsys):
    out = tmp_path / "w"
    rc = main(["walk", "--case", "5", "--duration", "0.3", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    for k in SUMMARY_FIELDS:
        assert k in s, k
    assert s["case"] == 5 and s["kpz"] == 1100.0 and s["d"] == 1.0
    assert s["fell"] == (s["fall_time_s"] is not None) == (s["fall_reason"] is not None)
    assert abs(s["energy_residual_j"]) <= 1e-3 * max(1.0, abs(s["input_energy_j"]))
    for f in ("phase_portrait.png", "heights.png", "power.png", "gait_timeline.png", "gait_timeline.txt",
              "steps.csv", "events.csv"):
        assert (out / f).exists(), f
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("case 5 (Kp_z=1100, D=1):")


def test_two_runs_are_identical_apart_from_wall_clock():
    a, _ = run_walk(WalkSpec(case=4, duration_s=0.4))
    b, _ = run_walk(WalkSpec(case=4, duration_s=0.4))
    assert _strip(a) == _strip(b)


def test_explicit_gains_equal_the_named_case():
    a, _ = run_walk(WalkSpec(case=2, duration_s=0.2))
    b, _ = run_walk(WalkSpec(case=None, kpz=1050.0, d=1.0, duration_s=0.2))
    sa, sb = _strip(a), _strip(b)
    sa.pop("case"), sb.pop("case")
    assert sa == sb


@pytest.mark.parametrize("argv,msg", [
    (["walk", "--case", "9"], "unknown case 9"),
    (["walk", "--duration", "-1"], "--duration must be positive"),
    (["walk", "--case", "1", "--kpz", "1000", "--d", "1"], "either --case or --kpz"),
    (["walk", "--kpz", "1000"], "go together"),
    (["walk", "--out", "/proc/no/such/dir"], "cannot be written"),
    (["sweep", "--cases", "1,8"], "unknown case"),
    (["sweep", "--jobs", "0"], "--jobs must be at least 1"),
    (["search", "--budget", "0"], "must be positive"),
])
def test_bad_arguments_exit_2_before_work(argv, msg, capsys):
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


def test_bad_config_file_is_one_line_error(tmp_path):
    bad = tmp_path / "m.yaml"
    bad.write_text("paper: {}\n")
    r = subprocess.run([sys.executable, "-m", "vla_biped", "--config", str(bad), "walk", "--duration", "0.1",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2
    assert r.stderr.startswith("biped: error: ") and "Traceback" not in r.stderr


def test_interrupt_writes_partial_summary(tmp_path):
    """Ctrl-C (simulated by the stop flag) ends the run; the partial summary says so."""
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 1
    from biped_control.walk import write_outputs
    s, res = run_walk(WalkSpec(case=5, duration_s=5.0), stop_requested=stop)
    assert s["interrupted"] is True and s["simulated_time_s"] < 5.0
    write_outputs(tmp_path, s, res)
    assert json.loads((tmp_path / "summary.json").read_text())["interrupted"] is True


def test_gait_timeline_and_log(model):
    loop = ClosedLoop(model, control_params(model.config, case=5), duration_ns=300_000_000)
    res = loop.run()
    tl = gait_timeline(res.log)
    assert tl[0][0] == 0.0 and "/" in tl[0][1]
    assert np.all(np.diff(res.log[:, 0]) == 200_000)     # one row per sampling period, integer ns
