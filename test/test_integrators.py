"""The integrator choice (``simulation.integrator``): each scheme converges at its order,
and its energy books (its own discrete work) close at least at that order.

Zero torque from the configured standing start, 0.04 s (no contact event yet, so the
comparison is of the smooth flow), at 4e-4, 2e-4 and 1e-4 s against RK4 at 2.5e-5 s.
"""

import dataclasses

import numpy as np
import pytest

from biped_sim.config import ConfigError, INTEGRATORS
from biped_sim.model import load, model_from_config
from biped_sim.model_text import config_from_text, model_yaml
from biped_sim.plant import Plant

T_NS = 40_000_000
ORDER = {"rk4": 4, "heun": 2, "semi_implicit_euler": 1}


def _run(integrator: str, dt_ns: int) -> Plant:
    cfg = dataclasses.replace(load().config, integrator=integrator, sampling_time_ns=dt_ns)
    p = Plant(model_from_config(cfg))
    tau = np.zeros(p.tree.n)
    for _ in range(T_NS // dt_ns):
        p.step(tau=tau)
    assert p.t_ns == T_NS and not p.events
    return p


@pytest.fixture(scope="module")
def reference():
    return _run("rk4", 25_000)


def _residual(p: Plant) -> float:
    b = p.books
    return b.input - (p.mechanical_energy() - p.E_Q0) - b.losses()


def test_every_scheme_is_known():
    assert set(ORDER) == set(INTEGRATORS)


@pytest.mark.parametrize("integrator", sorted(ORDER))
def test_scheme_converges_at_its_order(integrator, reference):
    runs = [_run(integrator, dt) for dt in (400_000, 200_000, 100_000)]
    err = [float(np.max(np.abs(p.q - reference.q))) for p in runs]
    res = [abs(_residual(p)) for p in runs]
    k = 2.0 ** ORDER[integrator]
    for a, b in zip(err, err[1:]):
        assert 0.8 * k < a / b < 1.25 * k, (integrator, err)
    # the books are the scheme's own discrete work: their residual falls at least as fast
    for a, b in zip(res, res[1:]):
        assert a / b > 0.8 * k, (integrator, res)


def test_default_is_heun_and_round_trips():
    cfg = load().config
    assert cfg.integrator == "heun"
    other = dataclasses.replace(cfg, integrator="semi_implicit_euler")
    assert config_from_text(model_yaml(other)).integrator == "semi_implicit_euler"


def test_unknown_integrator_is_a_config_error():
    text = model_yaml(load().config).replace("integrator: heun", "integrator: leapfrog")
    with pytest.raises(ConfigError, match="leapfrog"):
        config_from_text(text)


STAGES = {"rk4": 4, "heun": 2, "semi_implicit_euler": 1}


@pytest.mark.parametrize("integrator", sorted(STAGES))
def test_work_counts_are_the_schemes_stages(integrator):
    """``Plant.integrator_stats`` counts the step's work: on the smooth flow (no event, no
    transition) a period costs the scheme's stages in contact solves and one evaluation of
    the event functions (at its end; the start's are the last period's, cached), plus one
    for the very first start state."""
    p = _run(integrator, 200_000)
    st = p.integrator_stats()
    periods = T_NS // 200_000
    assert st["contact_solves"] == STAGES[integrator] * periods, st
    assert st["event_evaluations"] == periods + 1, st
