"""The command line end to end where the other tests do not go: ``biped run`` (short), ``biped urdf``,
``biped bench`` (a bad ``--only``, the analysis and walk figures), a real ``biped sweep`` and ``biped search``
with ``--jobs 2``, and a bad value for every option of walk, sweep, search, run, urdf, analyze
that takes one: exit 2 (usage) before any work, the message naming the option or the value.
(test_walk_cli.py has the first few bad walk/sweep/search values.)"""

import csv
import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from vla_biped.cli import main


def _run(capsys, *argv):
    """(exit status, stdout, stderr) of ``biped argv`` in process; argparse's own errors
    (a bad choice, a value of the wrong type) exit through SystemExit."""
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


BAD = [
    # walk
    (["walk", "--case", "0"], "unknown case 0"),
    (["walk", "--case", "x"], "--case: invalid int value: 'x'"),
    (["walk", "--duration", "0"], "--duration must be positive, got 0.0"),
    (["walk", "--duration", "nan"], "--duration must be positive, got nan"),
    (["walk", "--duration", "abc"], "--duration: invalid float value: 'abc'"),
    (["walk", "--kpz", "-5", "--d", "1"], "gains must not be negative, got --kpz -5.0"),
    (["walk", "--kpz", "1000", "--d", "x"], "--d: invalid float value: 'x'"),
    (["walk", "--vision", "bogus"], "--vision: invalid choice: 'bogus'"),
    (["walk", "--vision", "camera", "--pixel-noise", "-1"], "--pixel-noise: must be >= 0 [px] (got -1.0)"),
    (["walk", "--vision", "camera", "--frame-rate", "0"], "--frame-rate: must be > 0 [Hz] (got 0.0)"),
    (["walk", "--vision", "camera", "--latency", "-0.1"], "--latency: must be in [0, 10] [s] (got -0.1)"),
    (["walk", "--vision", "camera", "--vision-policy", "guess"], "--vision-policy: invalid choice: 'guess'"),
    (["walk", "--vision", "camera", "--vision-target", "behind"], "--vision-target: invalid choice: 'behind'"),
    (["walk", "--vision", "camera", "--vision-seed", "x"], "--vision-seed: invalid int value: 'x'"),
    (["walk", "--pixel-noise", "1.0"], "needs --vision camera"),
    # sweep
    (["sweep", "--cases", "0"], "unknown case(s) [0]"),
    (["sweep", "--cases", "a"], "--cases must be comma-separated integers, got 'a'"),
    (["sweep", "--jobs", "-1"], "--jobs must be at least 1, got -1"),
    (["sweep", "--duration", "-1"], "--duration must be positive, got -1.0"),
    (["sweep", "--vision", "camera", "--pixel-noise", "-1"], "--pixel-noise: must be >= 0 [px] (got -1.0)"),
    (["sweep", "--out", "/proc/no/such/dir"], "cannot be written"),
    # search
    (["search", "--budget", "-3"], "must be positive, got -3"),
    (["search", "--jobs", "0"], "must be positive, got 200, 0"),
    (["search", "--horizon", "0"], "--horizon: a horizon must be positive, got '0'"),
    (["search", "--horizon", "10:50,20:40,30"], "--horizon: evaluation counts must increase, got '40'"),
    (["search", "--sigma", "2"], "--sigma must be in (0, 1], got 2.0"),
    (["search", "--cases", "9"], "unknown case(s) in '9'"),
    (["search", "--seed", "x"], "--seed: invalid int value: 'x'"),
    (["search", "--popsize", "x"], "--popsize: invalid int value: 'x'"),
    # run, urdf, bench, analyze, compare
    (["run", "--duration", "-1"], "--duration must be positive, got -1.0"),
    (["run", "--duration", "0"], "--duration must be positive, got 0.0"),
    (["urdf", "--root", "xyz"], "--root: invalid choice: 'xyz'"),
    (["urdf", "--pivot", "mid"], "--pivot: invalid choice: 'mid'"),
    (["bench", "--only", "nope"], "--only: unknown group(s) ['nope']"),
    (["bench", "--only", "dynamics,nope"], "--only: unknown group(s) ['nope']"),
    (["analyze", "x.mcap", "--out", "/proc/no/such/dir"], "cannot be written"),
    (["compare", "a", "b", "--labels", "one"], "--labels gives 1 label(s) for 2 input(s)"),
    (["--config", "/no/such/model.yaml", "urdf"], "/no/such/model.yaml"),
]


@pytest.mark.parametrize("argv, msg", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_option_values_exit_2_naming_them(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # nothing may be written where the tests run
    if argv[0] in ("analyze", "compare"):
        for name in ("x.mcap", "a", "b"):
            (tmp_path / name).write_bytes(b"\x89MCAP0\r\n")
    code, _out, err = _run(capsys, *argv)
    assert code == 2, err
    assert msg in err
    assert "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_search_popsize_below_two_is_a_usage_error(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _out, err = _run(capsys, "search", "--popsize", "1", "--budget", "2", "--horizon", "0.05",
                           "--cases", "4", "--out", str(tmp_path / "s"))
    assert code == 2 and "--popsize" in err


def test_urdf_prints_and_writes_the_model(capsys, tmp_path):
    code, out, err = _run(capsys, "urdf")
    assert code == 0, err
    robot = ET.fromstring(out)
    assert robot.tag == "robot" and len(robot.findall("link")) > 10 and robot.findall("joint")
    f = tmp_path / "left_heel.urdf"
    code, out, err = _run(capsys, "urdf", "--root", "left_foot", "--pivot", "heel", "-o", str(f))
    assert code == 0 and out == ""
    other = ET.fromstring(f.read_text())
    # rooted elsewhere: another tree of the same links
    assert {l.get("name") for l in other.findall("link")} >= {l.get("name") for l in robot.findall("link")} - {"world"}
    assert f.read_text() != ET.tostring(robot, encoding="unicode")


def test_run_is_the_case_4_walk_with_its_report(tmp_path):
    """``biped run`` with a short --duration (the default is the 30 s main job), as its own
    process (its progress printer holds the stderr of its import)."""
    out = tmp_path / "main"
    r = subprocess.run([sys.executable, "-m", "vla_biped", "run", "--duration", "0.05", "--out", str(out)],
                       capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    stdout = r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["case"] == 4 and s["duration_s"] == 0.05 and s["simulated_time_s"] == pytest.approx(0.05)
    assert "case 4" in stdout
    assert (out / "bag" / "metadata.yaml").exists() and (out / "stick_figures.png").stat().st_size > 1000


def test_bench_analysis_figure_quick(capsys):
    code, out, err = _run(capsys, "bench", "--only", "analysis", "--quick", "--json")
    assert code == 0, err
    fig = json.loads(out)
    assert fig["analysis_bag_s"] == 2.0 and fig["analysis_periods"] == 10_000
    assert fig["analysis_wall_s"] > 0 and set(fig) >= {"analysis_periods_per_s", "machine"}


def test_bench_walk_figure_quick_is_the_median_of_its_walks(capsys):
    """The walk figure (5 s walks with --quick): its real-time factor and period cost are
    those of the median of the walks it lists, for the model's integrator and for RK4."""
    from vla_biped.bench import WALK_REPEATS
    code, out, err = _run(capsys, "bench", "--only", "walk", "--quick", "--json")
    assert code == 0, err
    fig = json.loads(out)
    for sfx in ("", "_rk4"):
        runs = fig[f"walk_real_time_factor_runs{sfx}"]
        assert len(runs) == WALK_REPEATS and runs == sorted(runs) and runs[0] > 0
        assert fig[f"walk_real_time_factor{sfx}"] == runs[len(runs) // 2]
        # the median walk's period cost: 0.2 ms simulated per period over its real-time factor
        assert fig[f"walk_us_per_period{sfx}"] == pytest.approx(200.0 / runs[len(runs) // 2], rel=0.02)
        assert fig[f"walk_contact_solves_per_period{sfx}"] >= 1.0
    assert fig["walk_fell"] is False and fig["sweep_wall_s"] > 0 and fig["search_evals_per_min"] > 0


def test_sweep_two_cases_on_two_jobs(capsys, tmp_path):
    out = tmp_path / "sweep"
    code, stdout, err = _run(capsys, "sweep", "--cases", "4,5", "--jobs", "2", "--duration", "0.1", "--no-plots",
                             "--out", str(out))
    assert code == 0, err
    rows = list(csv.DictReader((out / "table.csv").open()))
    assert [r["case"] for r in rows] == ["4", "5"]
    for case in (4, 5):
        s = json.loads((out / f"case{case}" / "summary.json").read_text())
        assert s["case"] == case and s["simulated_time_s"] == pytest.approx(0.1)
    assert "case 4" in stdout and "case 5" in stdout


def test_search_tiny_budget_on_two_jobs(capsys, tmp_path):
    out = tmp_path / "search"
    code, _stdout, err = _run(capsys, "search", "--budget", "2", "--jobs", "2", "--horizon", "0.1", "--cases", "4",
                              "--popsize", "2", "--out", str(out))
    assert code == 0, err
    trace = list(csv.DictReader((out / "trace.csv").open()))
    assert len(trace) == 2
    best = json.loads((out / "best.json").read_text())
    assert (out / "best_config.yaml").exists() and best
