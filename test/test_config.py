"""Model file loading and validation: every bad input names its field and value."""

import copy
import dataclasses

import pytest
import yaml

from biped_sim.config import DEFAULT_MODEL_PATH, load_model, parse_model, with_choices
from biped_sim.errors import ConfigError


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(DEFAULT_MODEL_PATH.read_text())


def test_default_file_matches_table_one(model):
    cfg = model.config
    assert cfg.total_mass == pytest.approx(64.2, abs=1e-12)
    assert cfg.links["upper_body"].mass == 21.5
    assert cfg.links["upper_arm"].damping == 0.03
    assert cfg.sampling_time_ns == 200_000
    assert cfg.mu_static == 1.0 and cfg.mu_kinetic == 0.7
    assert cfg.cases[4] == (1100.0, 0.8)
    assert cfg.psi_desired == (0.0, 0.0, 2.30)


def test_config_is_immutable(model):
    # ModelConfig is a frozen dataclass: assignment raises the standard library's error (the
    # project's ConfigError is for bad model files, below), naming the field
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign to field 'gravity'"):
        model.config.gravity = 1.0
    with pytest.raises(TypeError):
        model.config.links["head"] = None


def _mutate(raw, path, value, delete=False):
    d = copy.deepcopy(raw)
    node = d
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize("path,value,delete,field,fragment", [
    (("paper", "links", "head", "mass"), None, True, "paper.links.head.mass", "missing"),
    (("paper", "links", "foot", "mass"), -1.3, False, "paper.links.foot.mass", "positive"),
    (("paper", "links", "hand", "length"), "long", False, "paper.links.hand.length", "expected a number"),
    (("paper", "gravity"), True, False, "paper.gravity", "expected a number"),
    (("paper", "colour"), "red", False, "paper.colour", "unknown key"),
    (("paper", "sampling_time_ns"), 2.0e-4, False, "paper.sampling_time_ns", "positive integer"),
    (("open_choices", "foot_length", "value"), 0.5, False, "open_choices.foot_length.value", "outside"),
    (("open_choices", "q8_axis", "value"), "yaw", False, "open_choices.q8_axis.value", "not one of"),
    (("open_choices", "sign_t5", "value"), True, False, "open_choices.sign_t5.value", "not one of"),
    (("open_choices", "ankle_range", "value"), [0.5, -0.5], False, "open_choices.ankle_range.value", "low <= high"),
    (("initial_state", "support_side"), "middle", False, "initial_state.support_side", "left"),
    (("paper", "friction", "mu_kinetic"), 1.5, False, "paper.friction.mu_kinetic", "exceeds"),
])
def test_bad_fields_are_named(raw, path, value, delete, field, fragment):
    with pytest.raises(ConfigError) as ei:
        parse_model(_mutate(raw, path, value, delete))
    assert ei.value.field == field
    assert fragment in str(ei.value)
    if not delete:
        assert repr(value) in str(ei.value) or str(value) in str(ei.value) or fragment == "unknown key"


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_model(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("paper: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_model(bad)


def test_with_choices_validates(model):
    before = model.config.choice("q8_axis")
    other = "twist" if before == "roll" else "roll"
    cfg = with_choices(model.config, q8_axis=other, foot_length=0.24)
    assert cfg.choice("q8_axis") == other and cfg.choice("foot_length") == 0.24
    assert model.config.choice("q8_axis") == before          # the original is untouched
    with pytest.raises(ConfigError, match="outside"):
        with_choices(model.config, foot_length=0.1)
    with pytest.raises(ConfigError, match="unknown open choice"):
        with_choices(model.config, bogus=1)
