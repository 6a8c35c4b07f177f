"""The support model (simulation.support_model): the paper's rooted support (Eq. 15, the
default) holds a pulling support on the floor and reports the pull; the unilateral option
ends such a run as a flight.  Scenario: the robot standing flat on its support foot with a
hip torque of -600 N m (tree order) for 20 ms, which drives the body down faster than free
fall, so that the support's normal force must pull to keep the foot on the floor."""

import dataclasses

import numpy as np
import pytest

from biped_sim import contact as C
from biped_sim.config import ConfigError, load_model, parse_model, with_choices
from biped_sim.model import load, model_from_config
from biped_sim.plant import Plant

YANK_JOINT, YANK_TAU, YANK_STEPS = 4, -600.0, 100    # 20 ms: before the free foot touches down


# the scenario's own posture and stops (the defaults it was built on), so that it does not
# move with the walking defaults of config/model.yaml
SCENE = dict(initial_free_hip=0.292, initial_free_knee=-0.3546, initial_free_ankle=0.3979,
             initial_lean=-0.0328, tiptoe_stop=None, ankle_offset=0.0563, knee_stop=0.0637,
             ankle_range=[-0.8345, 0.4738], stop_stiffness=1257.0, stop_damping=0.163, min_step_time=0.1117)


def _model(support_model):
    cfg = dataclasses.replace(with_choices(load().config, **SCENE), support_model=support_model)
    return model_from_config(cfg)


def _yank(plant, steps=YANK_STEPS):
    tau = np.zeros(18)
    tau[YANK_JOINT] = YANK_TAU
    normals, flat, sole_z = [], [], []
    s = plant.root.side
    for _ in range(steps):
        plant.step(tau=tau)
        if plant.fallen is not None:
            break
        normals.append(plant.contact_forces()["support_normal"])
        flat.append(plant.gait_mode().support_contact == "flat")
        sole_z.append(min(plant.point(f"{s}_toe")[2], plant.point(f"{s}_heel")[2]))
    return np.array(normals), np.array(flat), np.array(sole_z)


@pytest.fixture(scope="module")
def rooted_run():
    p = Plant(_model("rooted"))
    normals, flat, sole_z = _yank(p)
    return p, normals, flat, sole_z


def test_rooted_is_the_default_and_unknown_models_are_rejected():
    assert load_model().support_model == "rooted"
    import yaml

    from biped_sim.config import DEFAULT_MODEL_PATH
    data = yaml.safe_load(DEFAULT_MODEL_PATH.read_text())
    data["simulation"]["support_model"] = "glued"
    with pytest.raises(ConfigError, match="support_model.*glued"):
        parse_model(data)


def test_rooted_support_holds_a_pull_and_goes_on(rooted_run):
    p, normals, flat, sole_z = rooted_run
    assert p.fallen is None
    assert normals.min() < -1000.0                      # it really pulls (kN)
    # held on the floor, flat (a pulled flat foot does not rock onto a sole point)
    assert np.abs(sole_z).max() < 1e-6
    assert flat[normals < 0].all()
    kinds = [e.kind for e in p.events]
    assert "support_pull" in kinds
    # a flight is never declared, and nothing else ended the run
    assert not any(k in ("fall", "simulator_failure") for k in kinds)


def test_pull_books_equal_the_force_history(rooted_run):
    """The pull time, impulse and most negative force are the integral of the support's
    normal force while it pulls; with no event inside a period, each period is one interval
    whose start force is what contact_forces() reports (sampled at the start of each step)."""
    p, normals, _, _ = rooted_run
    pull = p.support_pull
    dt = p.dt_ns * 1e-9
    # contact_forces() after step k is the start force of step k (the last interval's)
    assert pull.min_force_n == pytest.approx(normals.min(), rel=1e-12)
    neg = normals[normals < -C.TOL_F]
    assert pull.time_s == pytest.approx(len(neg) * dt, rel=1e-9)
    assert pull.impulse_ns == pytest.approx(-neg.sum() * dt, rel=1e-9)
    assert pull.episodes == sum(1 for e in p.events if e.kind == "support_pull") >= 1


def test_energy_books_close_while_the_support_pulls(rooted_run):
    p, _, _, _ = rooted_run
    assert abs(p.books.input) > 10.0
    assert abs(p.energy_residual()) < 1e-3 * abs(p.books.input)
    assert p.check_books()


def test_unilateral_support_ends_the_same_run_as_a_flight():
    p = Plant(_model("unilateral"))
    _yank(p)
    assert p.fallen is not None and not p.fallen.simulator
    assert p.fallen.reason.startswith("flight")
    assert p.fallen.t_ns < YANK_STEPS * p.dt_ns
    assert p.support_pull.time_s == 0.0


def test_a_slipping_support_that_pulls_sticks():
    """While the yank pulls (after 2 ms), the support is set slipping forward at 0.05 m/s:
    friction needs a pressing foot, so it sticks at once by a plastic tangential impulse,
    which only dissipates, and the books still close."""
    p = Plant(_model("rooted"))
    _yank(p, steps=10)
    assert p.gait_mode().support_slip == "stick" and p.contact_forces()["support_normal"] < 0.0
    n_ev, t0 = len(p.events), p.t_ns
    p.modes.support_slipping = 1
    p.modes.support_slip_sign = 1
    p.qd[0] = 0.05
    E_before = p.mechanical_energy()
    tau = np.zeros(18)
    tau[YANK_JOINT] = YANK_TAU
    p.step(tau=tau)
    new = p.events[n_ev:]
    assert [e.kind for e in new] == ["support_stick"] and new[0].t_ns == t0
    assert p.gait_mode().support_slip == "stick"
    assert p.qd[0] == 0.0
    assert p.books.impact > 0.0
    assert p.mechanical_energy() < E_before + abs(p.books.input)
