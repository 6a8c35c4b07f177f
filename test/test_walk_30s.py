"""The slow tier: each paper case walks 30 s in-process with the defaults of
config/model.yaml: no fall, no simulator failure, at least 30 support exchanges, at least
6 m, and energy books that close to 1e-3 of the input.

Cases 1-3 (the lower Kp_z) do not walk 30 s with the defaults yet (they fall at 5-6 s;
docs/search.md); they are strict expected failures, so that a model file with which they
walk makes this tier fail until the marks are removed."""

import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_sim.model import load

WALKS = {4: True, 5: True, 1: False, 2: False, 3: False}


@pytest.mark.slow
@pytest.mark.parametrize("case", [
    pytest.param(c, marks=() if walks else pytest.mark.xfail(strict=True, reason="falls at 5-6 s (issue 11)"))
    for c, walks in WALKS.items()])
def test_case_walks_30_s(case):
    model = load()
    res = ClosedLoop(model, control_params(model.config, case=case), duration_ns=30_000_000_000).run()
    p = res.plant
    assert p.fallen is None, p.fallen
    assert p.t_ns == 30_000_000_000
    assert p.steps >= 30
    assert p.support_positions[-1] - p.support_positions[0] >= 6.0
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input)
