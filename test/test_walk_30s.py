"""The slow tier: each paper case walks 30 s in-process with the defaults of
config/model.yaml: no fall, no simulator failure, at least 30 support exchanges, at least
6 m, energy books that close to 1e-3 of the input (issue 11's goal; docs/search.md), and the
walk settles onto its cycle by the section criterion of ``biped analyze`` (so that each
case's bag gives the cycle's Floquet multipliers)."""

import pytest

from biped_control.cycle import section_transient
from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_sim.model import load


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2, 3, 4, 5])
def test_case_walks_30_s_and_settles(case):
    model = load()
    res = ClosedLoop(model, control_params(model.config, case=case), duration_ns=30_000_000_000).run()
    p = res.plant
    assert p.fallen is None, p.fallen
    assert p.t_ns == 30_000_000_000
    assert p.steps >= 30
    assert p.support_positions[-1] - p.support_positions[0] >= 6.0
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input)
    sec = section_transient(exchanges=res.exchanges, log=res.log, dt_ns=p.dt_ns)
    assert sec.steps is not None, sec.settling.message
