"""Joint range stops (open choices knee_stop, knee_flexion_stop, hip_range, ankle_range,
waist_range; stop_model constraint | spring): a constant torque drives the joint of the
free leg (in the air) or the waist into its limit.  With the stop off the same torque takes
the joint past the limit (so each check can fail); with a constraint stop the joint never
passes it (a plastic stop impact, ``stop_hit``), with a spring stop it passes by about
torque / stiffness; the energy books close either way."""

import numpy as np
import pytest

from biped_sim.config import with_choices
from biped_sim.model import load, model_from_config
from biped_sim.plant import Plant

# (open choice, value, anatomical joint, limit, torque sign on the anatomical angle)
STOPS = [
    ("knee_stop", 0.0, "right_knee", 0.0, +1),                 # hyperextension: knee <= 0
    ("knee_flexion_stop", -1.0, "right_knee", -1.0, -1),       # flexion: knee >= -1.0
    ("hip_range", [-0.3, 0.5], "right_hip", 0.5, +1),          # flexion limit
    ("hip_range", [-0.1, 0.5], "right_hip", -0.1, -1),          # extension (posture below: the foot stays clear)
    ("ankle_range", [-0.3, 0.3], "right_ankle", 0.3, +1),
    ("ankle_range", [-0.3, 0.3], "right_ankle", -0.3, -1),
    ("waist_range", [-0.05, 0.05], "waist", 0.05, +1),
    ("waist_range", [-0.05, 0.05], "waist", -0.05, -1),
]
TORQUE = 40.0       # N m on the anatomical joint
STEPS = 1500        # 0.3 s
OFF = dict(knee_stop=None, knee_flexion_stop=None, hip_range=None, ankle_range=None, waist_range=None)
# the start posture the limits above are placed around (free hip 0.25, knee -0.3, ankle 0)
POSTURE = dict(initial_free_hip=0.25, initial_free_knee=-0.3, initial_free_ankle=0.0, initial_lean=0.0)
# swinging the thigh back, a knee bent by 0.3 rad brings the toe to the floor: fold it more
POSTURE_BY_JOINT = {("right_hip", -1): dict(initial_free_hip=0.4, initial_free_knee=-0.8, initial_free_ankle=0.3)}


def _run(name, value, joint, sign, *, stop_model="constraint", stiffness=2000.0):
    posture = dict(POSTURE, **POSTURE_BY_JOINT.get((joint, sign), {}))
    vals = dict(OFF, **posture, stop_model=stop_model, stop_stiffness=stiffness, stop_damping=20.0)
    if value is not None:
        vals[name] = value
    p = Plant(model_from_config(with_choices(load().config, **vals)))
    names = list(p.anatomical()[0])
    assert p.root.side == "left"                     # the right leg is the free leg
    k = names.index(joint)
    angles = []
    for _ in range(STEPS):
        tau = np.zeros(18)
        tau[2 + k] = p.tree.sign[2 + k] * sign * TORQUE   # tree order = pelvis-outward after the root
        p.step(tau=tau)
        angles.append(p.anatomical()[1][k])
        if p.fallen is not None:
            break
    return p, np.array(angles)


def _extreme(angles, sign):
    return angles.max() if sign > 0 else angles.min()


@pytest.mark.parametrize("name,value,joint,limit,sign", STOPS, ids=[f"{s[2]}{'+' if s[4] > 0 else '-'}" for s in STOPS])
def test_constraint_stop_holds_the_limit(name, value, joint, limit, sign):
    _, free = _run(name, None, joint, sign)
    assert sign * (_extreme(free, sign) - limit) > 0.02, "without the stop the torque must pass the limit"
    p, held = _run(name, value, joint, sign)
    assert sign * (_extreme(held, sign) - limit) <= 1e-6
    assert any(e.kind == "stop_hit" and e.detail.startswith(joint) for e in p.events)
    assert abs(p.energy_residual()) < 1e-3 * max(abs(p.books.input), 1.0)


@pytest.mark.parametrize("name,value,joint,limit,sign", STOPS[:3], ids=[s[2] for s in STOPS[:3]])
def test_spring_stop_gives_by_torque_over_stiffness(name, value, joint, limit, sign):
    k = 2000.0
    p, held = _run(name, value, joint, sign, stop_model="spring", stiffness=k)
    _, free = _run(name, None, joint, sign)
    over = sign * (_extreme(held, sign) - limit)
    # a static balance would give TORQUE / k (0.02 rad); the swing into the stop adds its
    # dynamics; without the stop the joint goes well past that
    bound = 4.0 * TORQUE / k
    assert sign * (_extreme(free, sign) - limit) > 2 * bound
    assert 0.0 < over < bound
    assert abs(p.energy_residual()) < 1e-3 * max(abs(p.books.input), 1.0)


def _tiptoe_run(limit, sign):
    """A constant torque at the support ankle rocks the support foot onto its toe (sign +1)
    or its heel (-1); recorded while the left foot is still the support."""
    vals = dict(OFF, **POSTURE, stop_model="constraint", tiptoe_stop=limit)
    p = Plant(model_from_config(with_choices(load().config, **vals)))
    pivot = []
    for _ in range(STEPS):
        tau = np.zeros(18)
        tau[2] = sign * 150.0
        p.step(tau=tau)
        if p.root.side != "left" or p.fallen is not None:
            break
        pivot.append(p.q[1])
    return p, np.abs(pivot)


@pytest.mark.parametrize("sign", [1, -1], ids=["toe", "heel"])
def test_tiptoe_stop_holds_the_support_foot(sign):
    limit = 0.2
    _, free = _tiptoe_run(None, sign)
    assert free.max() > limit + 0.05, "without the stop the foot must rock past the limit"
    p, held = _tiptoe_run(limit, sign)
    assert held.max() <= limit + 1e-6
    assert any(e.kind == "stop_hit" for e in p.events)
    assert abs(p.energy_residual()) < 1e-3 * max(abs(p.books.input), 1.0)


def test_tiptoe_stop_is_off_in_model_files_without_it(tmp_path):
    import yaml
    from biped_sim.config import DEFAULT_MODEL_PATH, load_model
    data = yaml.safe_load(DEFAULT_MODEL_PATH.read_text())
    del data["open_choices"]["tiptoe_stop"]
    path = tmp_path / "old_model.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    cfg = load_model(str(path))
    assert cfg.choice("tiptoe_stop") is None
    assert cfg.open_choices["tiptoe_stop"].range == (0.2, 2.5)
