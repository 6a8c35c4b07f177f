"""biped search: the walking-only score, its optional cycle term, the horizon schedule, and a
tiny search end to end through the CLI (trace, best model file, resume)."""

import csv

import pytest
import yaml

from biped_control.search import case_score, horizon_at, parse_horizons
from biped_sim.config import load_model
from vla_biped.cli import main

WALK = {"time_s": 30.0, "forward_steps": 50, "progress_m": 6.0, "head_above_waist_m": 0.6}


def test_score_terms_and_bounds():
    assert case_score(WALK, 30.0) == pytest.approx(4.0)
    # standing still on one leg for the whole horizon: survival and posture only
    stand = dict(WALK, forward_steps=0, progress_m=0.0)
    assert case_score(stand, 30.0) == pytest.approx(1.0)
    # falling at half the horizon weights every term by the survival
    half = dict(WALK, time_s=15.0)
    assert case_score(half, 30.0) == pytest.approx(0.5 * (0.5 + 1.5 + 1.5 + 0.5))
    # walking backwards is no progress
    assert case_score(dict(WALK, progress_m=-3.0), 30.0) == pytest.approx(2.5)


def test_cycle_term_only_when_asked_and_only_after_settling():
    settled = dict(WALK, settle_s=6.0)
    assert case_score(settled, 30.0) == pytest.approx(4.0)                 # weight 0: walking only
    assert case_score(settled, 30.0, 1.0) == pytest.approx(4.0 + 24.0 / 30.0)
    assert case_score(dict(WALK, settle_s=None), 30.0, 1.0) == pytest.approx(4.0)
    assert case_score(WALK, 30.0, 1.0) == pytest.approx(4.0)                # no settle figure at all


def test_horizon_schedule():
    sched = parse_horizons("10:300,20:600,30")
    assert sched == [(10.0, 300), (20.0, 600), (30.0, None)]
    assert [horizon_at(sched, n) for n in (0, 299, 300, 599, 600, 10_000)] == [10, 10, 20, 20, 30, 30]
    for bad in ("", "0", "10,20", "10:300,20:200,30", "-5", "x"):
        with pytest.raises(ValueError):
            parse_horizons(bad)


def test_bad_search_arguments_exit_2(capsys, tmp_path):
    for args in (["--cycle-weight", "-1"], ["--sigma", "0"], ["--cases", "9"], ["--horizon", "10:5,20:3,30"]):
        assert main(["search", "--out", str(tmp_path / "s"), *args]) == 2
        assert "error" in capsys.readouterr().err


@pytest.mark.slow
def test_a_tiny_search_writes_its_trace_and_a_loadable_best(tmp_path, capsys):
    out = tmp_path / "search"
    args = ["search", "--budget", "2", "--popsize", "2", "--jobs", "1", "--horizon", "0.05",
            "--cases", "4", "--sigma", "0.01", "--cycle-weight", "0.5", "--out", str(out)]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "trace.csv")))
    assert [int(r["eval"]) for r in rows] == [1, 2]
    assert all("case4_settle" in r and float(r["horizon_s"]) == 0.05 for r in rows)
    cfg = load_model(str(out / "best_config.yaml"))
    best = yaml.safe_load(open(out / "best.json"))
    assert best["walks"] == 2 and best["simulator_failures"] == 0
    assert cfg.choice("q8_axis") == best["values"]["q8_axis"]
    assert "of 4.5" in capsys.readouterr().out
    # resume continues the same trace
    assert main([*args[:2], "4", *args[3:], "--resume"]) == 0
    assert len(list(csv.DictReader(open(out / "trace.csv")))) == 4


def test_cycle_criterion_picks_the_settle_figure():
    """--cycle-criterion section scores the section states' settling (cycle_s), the stricter
    criterion of biped analyze; steps (the default) the step times' (settle_s)."""
    r = dict(WALK, settle_s=6.0, cycle_s=18.0)
    assert case_score(r, 30.0, 1.0) == pytest.approx(4.0 + 24.0 / 30.0)
    assert case_score(r, 30.0, 1.0, "section") == pytest.approx(4.0 + 12.0 / 30.0)
    assert case_score(dict(r, cycle_s=None), 30.0, 1.0, "section") == pytest.approx(4.0)
    with pytest.raises(KeyError):
        case_score(r, 30.0, 1.0, "never")
