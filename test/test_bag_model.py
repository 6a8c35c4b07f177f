"""A bag carries the complete model file it was recorded with, and its analysis uses it."""

import dataclasses
import json
from types import MappingProxyType

import pytest

from vla_biped.analysis.bag_model import bag_model_text, model_for_bag
from vla_biped.analysis.replay import replay
from support.synthetic_bag import synthesize_bag
from biped_sim.config import DEFAULT_MODEL_PATH, load_model, with_choices
from biped_sim.model import load, model_from_config
from biped_sim.model_text import MODEL_KEY, config_from_text, model_yaml


@pytest.fixture(scope='module')
def other_model(first_guess_model):
    """Not the installed model: the first guesses (foot 0.26 m, ankle 0.06 m) and longer shanks."""
    cfg = first_guess_model.config
    links = dict(cfg.links)
    links['lower_leg'] = dataclasses.replace(links['lower_leg'], length=0.43)
    return model_from_config(dataclasses.replace(cfg, links=MappingProxyType(links)))


def _cli(capsys, *argv):
    from vla_biped.cli import main
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_model_file_round_trips():
    cfg = load_model()
    assert model_yaml(cfg) == DEFAULT_MODEL_PATH.read_text()       # the file itself, comments kept
    var = with_choices(cfg, foot_length=0.24, ankle_range=[-0.5, 0.5], q8_axis='roll')
    text = model_yaml(var)
    assert text.startswith('# vla_biped model: the configuration of the run')
    assert config_from_text(text) == var and config_from_text(text) != cfg
    # a configuration changed beyond its open choices is written out field by field
    import dataclasses as dc
    moved = dc.replace(var, gravity=9.7, upper_body_box=(0.3, 0.25, 0.41))
    assert config_from_text(model_yaml(moved)) == moved


def test_recorder_writes_the_model_as_an_mcap_metadata_record(other_model, tmp_path):
    from mcap.reader import make_reader

    text = model_yaml(other_model.config)
    synthesize_bag(tmp_path / 'b', duration_s=0.2, step_time_s=0.05, model=other_model,
                   custom_data={MODEL_KEY: text, 'vla_biped.case': '4'})
    mcap = next((tmp_path / 'b').glob('*.mcap'))
    with open(mcap, 'rb') as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta[MODEL_KEY] == {'model.yaml': text}
    meta_yaml = (tmp_path / 'b' / 'metadata.yaml').read_text()
    assert MODEL_KEY not in meta_yaml and 'vla_biped.case' in meta_yaml
    assert bag_model_text(tmp_path / 'b')[0] == text
    # a killed recorder's file (no summary, cut mid-chunk) still carries it: it precedes the first chunk
    data = mcap.read_bytes()
    cut = tmp_path / 'killed.mcap'
    cut.write_bytes(data[:len(data) // 2])
    got = bag_model_text(cut)
    assert got is not None and got[0] == text and 'MCAP metadata record' in got[1]


def test_a_bag_with_a_non_default_model_is_analysed_with_its_own(other_model, tmp_path, capsys):
    bag = tmp_path / 'bag'
    synthesize_bag(bag, duration_s=0.3, step_time_s=0.05, model=other_model,
                   custom_data={MODEL_KEY: model_yaml(other_model.config)})
    rep = replay(bag)                                            # no model given: the bag's
    assert rep.model_check['urdf_matches'] is True
    assert rep.model_check['pelvis_tf_samples'] > 10 and rep.model_check['pelvis_tf_max_error_m'] < 1e-9
    wrong = replay(bag, load())                                  # the installed model does not fit
    assert wrong.model_check['pelvis_tf_max_error_m'] > 1e-3 and wrong.model_check['urdf_matches'] is False
    code, out, err = _cli(capsys, 'analyze', str(bag), '--out', str(tmp_path / 'a'), '--no-plots', '--quiet')
    assert code == 0, err
    info = json.loads((tmp_path / 'a' / 'analysis.json').read_text())
    assert info['model']['origin'] == 'bag' and info['model']['note'] is None
    assert info['model_check']['pelvis_tf_max_error_m'] < 1e-9
    assert 'another model' not in err and 'model for the kinematics: MCAP metadata record' in err
    # --config overrides the bag's model, and says so
    code, out, err = _cli(capsys, 'analyze', str(bag), '--config', str(DEFAULT_MODEL_PATH), '--out',
                          str(tmp_path / 'c'), '--no-plots', '--quiet')
    assert code == 0
    info = json.loads((tmp_path / 'c' / 'analysis.json').read_text())
    assert info['model']['origin'] == 'config' and 'overrides it' in info['model']['note']
    assert info['model_check']['pelvis_tf_max_error_m'] > 1e-3 and 'overrides it' in err


def test_a_bag_without_a_model_falls_back_to_the_installed_one_and_says_so(model, tmp_path, capsys):
    bag = tmp_path / 'old'
    synthesize_bag(bag, duration_s=0.2, step_time_s=0.05, model=model)
    ch = model_for_bag(bag)
    assert ch.origin == 'installed' and 'carries no model file' in ch.note
    code, out, err = _cli(capsys, 'analyze', str(bag), '--out', str(tmp_path / 'a'), '--no-plots', '--quiet')
    assert code == 0 and 'biped: note: the bag carries no model file (vla_biped.model)' in err
    # a model file that does not validate is not used
    bad = tmp_path / 'bad'
    synthesize_bag(bad, duration_s=0.2, step_time_s=0.05, model=model, custom_data={MODEL_KEY: 'paper: 1\n'})
    ch = model_for_bag(bad)
    assert ch.origin == 'installed' and 'is not valid' in ch.note


def test_a_graph_run_bag_carries_its_model(first_guess_model, tmp_path, capsys):
    """The node graph's recorder: the run's (non-default) model in the bag, used by analyze."""
    from biped_control.params import control_params
    from vla_biped.nodes.graph import run_graph

    m = first_guess_model
    _summary, res = run_graph(m, control_params(m.config, case=5), 60_000_000, tmp_path, case=5)
    text, where = bag_model_text(res.bag)
    assert config_from_text(text) == m.config and m.config != load().config
    code, out, err = _cli(capsys, 'analyze', str(res.bag), '--out', str(tmp_path / 'a'), '--no-plots', '--quiet')
    assert code == 0, err
    info = json.loads((tmp_path / 'a' / 'analysis.json').read_text())
    assert info['model']['origin'] == 'bag'
    assert info['model_check']['urdf_matches'] is True and info['model_check']['pelvis_tf_max_error_m'] < 1e-9
