"""The step-size control of the hybrid step (simulation.substep_tolerance): an interval whose
error estimate (the scheme's end velocities against the explicit Euler step's) exceeds the
tolerance is halved, the sampling period staying the paper's 2e-4 s.

The scenario: a search candidate's case 5 (test/data/unresolved_interval_model.yaml) reaches,
at t = 20.26 s, a state (the rooted support pulled on its toe, the free foot rocking onto the
floor) whose one-period Heun interval has an error estimate of 21 rad/s.  With the fixed step
the interval ends with joint rates of 14 rad/s and 36.7 J more mechanical energy than the
books hold (the run ends as a simulator failure at the next check); halved, it is resolved
(the same state with 2, 4, 10, 40 or 200 sub-steps: residual -0.068 J, rates below 1.2 rad/s).
"""

import dataclasses
from pathlib import Path

import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_sim.config import ConfigError, load_model, parse_model
from biped_sim.model import load, model_from_config

DATA = Path(__file__).parent / "data"


def _walk(cfg, duration_ns, case=5):
    return ClosedLoop(model_from_config(cfg), control_params(cfg, case=case), duration_ns=duration_ns).run().plant


@pytest.fixture(scope="module")
def unresolved():
    return load_model(str(DATA / "unresolved_interval_model.yaml"))


def test_the_unresolved_interval_is_halved_and_the_books_close(unresolved):
    assert unresolved.substep_tolerance is None            # the file's own setting: off
    p = _walk(dataclasses.replace(unresolved, substep_tolerance=0.5), 20_300_000_000)
    st = p.integrator_stats()
    assert p.fallen is None, p.fallen
    assert st["halvings"] >= 1 and st["max_error_estimate"] > 10.0, st
    # the books close as everywhere else (the fixed step misses 36.7 J here: -85 J by 21 s)
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input), p.energy_residual()


def test_the_default_walk_never_needs_it():
    """The five default walks' largest estimate is 0.12-0.16 rad/s (docs/model.md), so the
    default tolerance (0.5) never halves an interval of theirs: 2 s of case 4 here."""
    cfg = load().config
    assert cfg.substep_tolerance == 0.5
    p = _walk(cfg, 2_000_000_000, case=4)
    st = p.integrator_stats()
    assert st["halvings"] == 0 and 0.0 < st["max_error_estimate"] < 0.5, st


def test_bad_tolerances_are_refused():
    import yaml

    data = yaml.safe_load((Path(__file__).parent.parent / "config" / "model.yaml").read_text())
    for bad in (0, -0.1, "x", float("nan")):
        data["simulation"]["substep_tolerance"] = bad
        with pytest.raises(ConfigError, match="substep_tolerance"):
            parse_model(data)
    del data["simulation"]["substep_tolerance"]
    assert parse_model(data).substep_tolerance is None
