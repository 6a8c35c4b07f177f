"""The step-size control of the hybrid step (simulation.substep_tolerance): an interval whose
error estimate (the scheme's end velocities against the explicit Euler step's) exceeds the
tolerance is halved, the sampling period staying the paper's 2e-4 s.

The scenario: a search candidate's case 5 (test/data/unresolved_interval_model.yaml) reaches,
at t = 20.26 s, a state (the rooted support pulled on its toe, the free foot rocking onto the
floor) whose one-period Heun interval has an error estimate of 21 rad/s.  With the fixed step
the interval ends with joint rates of 14 rad/s and 36.7 J more mechanical energy than the
books hold (the run ends as a simulator failure at the next check); halved, it is resolved
(the same state with 2, 4, 10, 40 or 200 sub-steps: residual -0.068 J, rates below 1.2 rad/s).

The tests start from that state (test/data/unresolved_interval_state.json: the hybrid state at
the start of that period and its torque, saved from the walk), not from the walk: the walk's
transient is chaotic, so a change of rounding in the dynamics (session 10's) takes the 20 s
of it elsewhere, and the state is never met again.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_sim.config import ConfigError, load_model, parse_model
from biped_sim.model import load, model_from_config
from biped_sim.plant import Plant
from biped_sim.tree import Root

DATA = Path(__file__).parent / "data"


def _walk(cfg, duration_ns, case=5):
    return ClosedLoop(model_from_config(cfg), control_params(cfg, case=case), duration_ns=duration_ns).run().plant


@pytest.fixture(scope="module")
def unresolved():
    return load_model(str(DATA / "unresolved_interval_model.yaml"))


def _period_from_the_saved_state(cfg):
    """The plant at the saved state (root, coordinates, contact mode, floor state), stepped
    over the one period with the saved torque."""
    s = json.loads((DATA / "unresolved_interval_state.json").read_text())
    p = Plant(model_from_config(cfg), state=(Root(s["side"], s["pivot"]), np.array(s["q"]), np.array(s["qd"]),
                                             np.array(s["W_p_root"])))
    hs, _ = p.kernel_buffers()
    hs.mode[:] = s["mode"]
    hs.fs[:] = s["fs"]
    assert p.mechanical_energy() == pytest.approx(s["E"], rel=1e-12)
    p.step(tau=np.array(s["tau"]))
    return p


def test_the_fixed_step_does_not_resolve_the_interval(unresolved):
    assert unresolved.substep_tolerance is None            # the file's own setting: off
    p = _period_from_the_saved_state(unresolved)
    st = p.integrator_stats()
    assert st["halvings"] == 0 and st["max_error_estimate"] > 10.0, st
    assert np.abs(p.qd).max() > 10.0
    assert p.energy_residual() < -50.0            # -85 J in one period: the books break


def test_the_unresolved_interval_is_halved_and_the_books_close(unresolved):
    p = _period_from_the_saved_state(dataclasses.replace(unresolved, substep_tolerance=0.5))
    st = p.integrator_stats()
    assert p.fallen is None, p.fallen
    assert st["halvings"] >= 1 and st["max_error_estimate"] > 10.0, st
    assert np.abs(p.qd).max() < 2.0
    # the books close as everywhere else (the fixed step misses 85 J here)
    assert abs(p.energy_residual()) < 1e-3, p.energy_residual()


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
