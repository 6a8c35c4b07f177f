"""The support-exchange decision on the humanoid (paper II.A: the contacting foot that stops
slipping becomes the support), its two rules (exchange_requires_airborne, min_step_time),
and the contact chatter of the walking runs that ended as simulator failures before."""

import numpy as np
import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_sim import contact as C
from biped_sim.config import with_choices
from biped_sim.model import load, model_from_config


def _walk(duration_s, case=4, **choices):
    cfg = with_choices(load().config, **choices) if choices else load().config
    loop = ClosedLoop(model_from_config(cfg), control_params(cfg, case=case), duration_ns=int(duration_s * 1e9))
    seen = []

    def on_exchange(plant, t_ns, _inner=loop._on_exchange):
        m = plant.modes
        seen.append({"t_ns": t_ns, "airborne": m.airborne, "contact": (m.free_toe, m.free_heel),
                     "slip": m.free_tangential})
        _inner(plant, t_ns)

    loop.plant.on_exchange = on_exchange
    res = loop.run()
    return res, seen


@pytest.fixture(scope="module")
def walk2():
    return _walk(2.0)


def test_an_exchange_is_a_sticking_touchdown_after_the_foot_was_airborne(walk2):
    res, seen = walk2
    p = res.plant
    assert p.fallen is None and p.steps >= 2 and len(seen) == p.steps
    for s in seen:
        assert s["airborne"] == 1                      # exchange_requires_airborne: true (default)
        assert s["contact"] != (0, 0)                  # the contacting foot is on the floor ...
        assert s["slip"] == C.STICK                    # ... and sticks
    # the new support is the old free foot: the sides alternate
    sides = [e.side for e in p.events if e.kind == "exchange"]
    assert all(a != b for a, b in zip(sides, sides[1:]))
    # after an exchange the new free foot must clear the floor again before the next one
    ex = [e.t_ns for e in p.events if e.kind == "exchange"]
    assert ex == p.exchange_times_ns


def test_min_step_time_defers_the_exchange(walk2):
    res, _ = walk2
    t_first = res.plant.exchange_times_ns[0]
    slow, seen = _walk(2.0, min_step_time=0.45)
    times = [0] + slow.plant.exchange_times_ns
    assert len(times) > 1
    assert min(np.diff(times)) >= 0.45e9
    # the first touchdown that stuck came before 0.45 s and waited (it was deferred)
    assert t_first < 0.45e9 <= slow.plant.exchange_times_ns[0]


def test_without_the_airborne_rule_an_exchange_needs_no_flight_of_the_foot():
    res, seen = _walk(1.0, exchange_requires_airborne=False, min_step_time=0.0)
    ref, seen_ref = _walk(1.0)
    assert all(s["airborne"] == 1 for s in seen_ref)
    # without the rule, double support exchanges at once, the foot never having left the floor
    assert any(s["airborne"] == 0 for s in seen)
    assert res.plant.steps > ref.plant.steps


def test_the_walk_that_chattered_runs_on(walk2):
    """Case 4 with the default model ended at 3.454 s as 'too many events inside one step'
    (a sole point released on the floor and touching down again at the same instant,
    dozens of times) before touchdowns were located where a released point comes back down;
    now it passes that instant, and no instant holds more than a handful of events."""
    res, _ = _walk(3.6)
    p = res.plant
    assert p.fallen is None
    t = np.array([e.t_ns for e in p.events])
    _, counts = np.unique(t, return_counts=True)
    assert counts.max() <= 8


def test_the_support_that_rocked_on_one_instant_runs_on():
    """The model card's all-five-cases set (case 5) ended at 0.86 s as 'too many events':
    the flat support's heel pulled (rock onto the toe) and in point contact that heel would
    be driven into the floor (put flat again), back and forth at one instant.  Such a cycle
    is now held for the instant (recorded as inconsistent_contact) and the run goes on."""
    vals = dict(foot_length=0.2613, ankle_offset=0.0552, psi_reference_offset=0.1764,
                psi_reference_slide_time=0.3852, knee_stop=0.0432, ankle_range=[-0.9134, 0.3668],
                stop_stiffness=2978.0, stop_damping=7.60, min_step_time=0.1236, initial_free_hip=0.2505,
                initial_free_knee=-0.397, initial_free_ankle=0.3855, initial_lean=-0.0485)
    res, _ = _walk(1.2, case=5, **vals)
    p = res.plant
    assert p.fallen is None, p.fallen
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input)


def test_repivot_and_heel_strike_on_the_humanoid(walk2):
    """In case 4 the support rocks between toe and heel (repivot: the same foot, the other
    pivot) and the free foot lands heel first (heel strike): the exchange comes at the
    instant of a heel touchdown that stuck."""
    res, _ = walk2
    ev = res.plant.events
    rep = [e for e in ev if e.kind == "repivot"]
    assert rep, "no repivot in 2 s of case 4"
    # each repivot names the new pivot, the other sole point of the same support foot
    assert all(e.detail in ("toe", "heel") for e in rep)
    heel_td = {e.t_ns for e in ev if e.kind == "touchdown" and e.detail == "heel"}
    exchanges = [e for e in ev if e.kind == "exchange"]
    assert any(e.t_ns in heel_td for e in exchanges)
    assert all("pivot heel" in e.detail for e in exchanges if e.t_ns in heel_td)


def test_a_deferred_exchange_waits_for_a_foot_on_the_floor():
    """min_step_time defers an exchange; when it comes due the free foot must still touch.
    In this model file the free heel lifted off one period before the deferred exchange came
    due (t = 0.4 s), and the plant rooted the tree at the foot in the air, dropping its
    pivot's 0.96 m/s unbooked (the books missed 24.5 J and the run ended as a simulator
    failure).  Every exchange now roots at a foot at rest on the floor, and the books close."""
    from pathlib import Path

    from biped_control.loop import ClosedLoop
    from biped_control.params import control_params
    from biped_sim.config import load_model
    from biped_sim.model import model_from_config
    cfg = load_model(str(Path(__file__).parent / "data" / "exchange_after_liftoff_model.yaml"))
    res = ClosedLoop(model_from_config(cfg), control_params(cfg, case=1), duration_ns=600_000_000).run()
    p = res.plant
    assert p.fallen is None, p.fallen
    lost = [abs(float(e.detail.rsplit("lost pivot vz ", 1)[1].split()[0])) for e in p.events if e.kind == "exchange"]
    assert lost and max(lost) < 1e-6, lost
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input)


def test_the_loop_keeps_the_section_state_of_every_exchange(walk2):
    """LoopResult.exchanges: one state per exchange, at its time, of the old support (the
    sides alternate), before re-rooting."""
    res, seen = walk2
    p = res.plant
    ex = res.exchanges
    assert len(ex) == p.steps == len(seen) and [x.t_ns for x in ex] == [s["t_ns"] for s in seen]
    assert [x.t_ns for x in ex] == list(p.exchange_times_ns)
    assert all(a.side != b.side for a, b in zip(ex, ex[1:]))
    assert all(x.q.shape == (18,) and x.qd.shape == (18,) and np.all(np.isfinite(x.q)) for x in ex)
    assert ex[-1].side != p.root.side          # the old support: the run ends on the new one
