"""Bag replay analysis: ``biped analyze`` reproduces the walk's summary from the bag alone,
the Floquet estimate on a bag whose return map is known, third-party bags, bad input,
``biped compare``."""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from biped_sim.log import L_LEN, L_PELVY, L_Q, L_WAISTZ, LOG_NAMES, mode_name
from biped_control.params import control_params
from biped_control.summary import SUMMARY_FIELDS
from biped_control.walk import write_outputs
from vla_biped.analysis.replay import (LOG_COLS, QLOG_EVERY, BagError, MissingTopicsError, ROOTS, mode_code_of,
                                       replay)
from vla_biped.analysis.report import WALL_FIELDS, cycle_stability, summary_of
from vla_biped.cli import main
from biped_sim.kinematics import forward_kinematics
from vla_biped.nodes import topics as T
from vla_biped.nodes.graph import run_graph
from vla_biped.ros.messages import typestore
from vla_biped.ros.qos import to_rosbags
from vla_biped.ros.recorder import BagRecorder, read_bag
from support.synthetic_bag import synthesize_bag

DURATION_NS = 400_000_000        # 0.4 s: a support exchange, tiptoe, slips (as test_graph)


def soft_params(model):
    base = control_params(model.config, case=5)
    return dataclasses.replace(base, kp=tuple(k * 0.1 for k in base.kp), d=base.d * 0.5)


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


@pytest.fixture(scope='module')
def walk(model, tmp_path_factory):
    """A node-graph walk (what ``biped walk`` runs) with its bag and its own summary.json."""
    out = tmp_path_factory.mktemp('walk')
    summary, res = run_graph(model, soft_params(model), DURATION_NS, out, case=5, handle_signals=False)
    write_outputs(out, summary, res, plots_on=False)
    return {'out': out, 'res': res, 'bag': res.bag,
            'summary': json.loads((out / 'summary.json').read_text())}


@pytest.fixture(scope='module')
def rep(model, walk):
    return replay(walk['bag'], model)


@pytest.fixture(scope='module')
def messages(walk):
    return list(read_bag(walk['bag']))


def _cli(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _compare_summaries(got, want, *, skip=()):
    for k in SUMMARY_FIELDS + ('settle_time_s',):
        if k in WALL_FIELDS or k in skip:
            continue
        assert got[k] == want[k], (k, got[k], want[k])


# ------------------------------------------------------------------- reproduction


def test_log_rebuilt_from_the_bag_bit_for_bit(walk, rep):
    log = walk['res'].log
    assert rep.log.shape == (log.shape[0], LOG_COLS)
    for j in range(LOG_COLS):
        assert np.array_equal(rep.log[:, j], log[:, j]), LOG_NAMES[j]
    # the tree coordinates every QLOG_EVERY periods (stick figures)
    assert np.array_equal(rep.qlog[:, L_Q:L_LEN], log[::QLOG_EVERY, L_Q:L_LEN])
    assert rep.read.truncated is False and rep.read.dropped_states == 0
    assert rep.model_check['urdf_matches'] and rep.model_check['pelvis_tf_max_error_m'] == 0.0
    # the ground truth is decimated (every 50 periods): the other rows' head heights are the
    # kinematics of the recorded state, the plant's to the bit (compared above)
    assert rep.read.head_from_kinematics == log.shape[0] - (log.shape[0] - 1) // 50 - 1


def test_the_previous_layout_reads_too(model, tmp_path):
    """A bag of the layout before the state was one message (/joint_states with the 16
    joints, the floating root on /support/joint_states, /clock and the ground truth every
    period) gives the same log, but for the head heights, which it takes from its ground
    truth (made up here: the synthetic bag's legacy writer)."""
    from biped_sim.log import L_HEADY, L_HEADZ

    a, b = tmp_path / 'state', tmp_path / 'legacy'
    synthesize_bag(a, duration_s=0.3, step_time_s=0.05, model=model)
    synthesize_bag(b, duration_s=0.3, step_time_s=0.05, model=model, layout='legacy')
    ra, rb = replay(a, model), replay(b, model)
    assert '/support/joint_states' in rb.read.topics and '/support/joint_states' not in ra.read.topics
    assert ra.read.head_from_kinematics > 0 and rb.read.head_from_kinematics == 0
    other = [j for j in range(LOG_COLS) if j not in (L_HEADZ, L_HEADY)]
    assert len(ra.log) == len(rb.log) == 1500
    assert np.array_equal(ra.log[:, other], rb.log[:, other])
    assert np.all(rb.log[:, L_HEADZ] == 1.6)
    assert [x.t_ns for x in ra.exchanges] == [x.t_ns for x in rb.exchanges]
    for x, y in zip(ra.exchanges, rb.exchanges):
        assert np.array_equal(x.q, y.q) and np.array_equal(x.qd, y.qd)
    assert ra.read.complete and rb.read.complete


def test_analyze_reproduces_the_walk_summary(walk, tmp_path, capsys):
    code, out, err = _cli(capsys, 'analyze', str(walk['bag']), '--out', str(tmp_path), '--no-plots', '--quiet')
    assert code == 0, err
    got = json.loads((tmp_path / 'summary.json').read_text())
    want = walk['summary']
    assert tuple(k for k in got if k != 'notes') == tuple(k for k in want if k != 'notes')
    # the stack's recorder writes the run's gains into the bag (custom data vla_biped.kpz, .d),
    # so every field is reproduced, the gains included (a bag without them: the third-party test)
    recorded = json.loads((tmp_path / 'analysis.json').read_text())['custom_data']
    assert float(recorded['vla_biped.kpz']) == want['kpz'] and float(recorded['vla_biped.d']) == want['d']
    _compare_summaries(got, want)                 # every field exactly (bitwise floats)
    assert got['wall_time_s'] is None and got['real_time_factor'] is None
    assert got['simulated_time_s'] > 0
    assert 'case 5' in out and 'cycle:' in out
    # the walk's other files, from the bag
    for name in ('steps.csv', 'events.csv', 'gait_timeline.txt'):
        assert (tmp_path / name).read_text() == (walk['out'] / name).read_text(), name


def test_waist_and_pelvis_match_the_reference_kinematics(model, rep):
    """The compiled kinematics of the replay against biped_sim.kinematics.forward_kinematics."""
    for i in np.linspace(0, len(rep.qlog) - 1, 5).astype(int):
        row = rep.qlog[i]
        root = ROOTS[2 * int(row[9] > 0.5) + int(row[12] < 0.5)]
        tree = model.tree(root)
        fr = forward_kinematics(tree, q=row[L_Q:L_Q + 18], W_p_root=row[13:16])
        pel = tree.body_names.index('pelvis')
        assert fr.W_com[pel][2] == pytest.approx(row[L_WAISTZ], abs=1e-12)
        assert fr.W_com[pel][1] == pytest.approx(row[L_PELVY], abs=1e-12)


def test_mode_names_round_trip():
    codes = [sc + 3 * ss + 6 * fc + 24 * fsl for sc in range(3) for ss in range(2) for fc in range(4)
             for fsl in range(2) if fc or not fsl]
    for c in codes:
        assert mode_code_of(mode_name(c)) == c
    with pytest.raises(BagError):
        mode_code_of('walking')


@pytest.mark.parametrize('how', ['interrupted', 'fall'])
def test_interrupted_and_fallen_runs(model, tmp_path, how):
    if how == 'interrupted':
        calls = []
        summary, res = run_graph(model, soft_params(model), 200_000_000, tmp_path, case=5, handle_signals=False,
                                 stop_requested=lambda: len(calls) > 3 or calls.append(1))
        assert summary['interrupted']
    else:   # hundredfold gains: the support foot leaves the floor at once
        base = control_params(model.config, case=4)
        params = dataclasses.replace(base, kp=tuple(k * 100 for k in base.kp))
        summary, res = run_graph(model, params, 50_000_000, tmp_path, case=4, handle_signals=False)
        if not summary['fell']:
            pytest.skip('this model configuration does not fall within 50 ms under hundredfold gains')
        assert summary['fall_reason']
    s = summary_of(replay(res.bag, model))
    _compare_summaries(s, dict(summary, settle_time_s=None))


# ------------------------------------------------------------------ third party


def _rewrite_rosbags(src_msgs, dst: Path, *, drop=(), reorder_joints=False, version=9):
    """The messages of a bag through ``rosbags.rosbag2.Writer`` and its own MCAP storage
    (as a third-party recorder leaves it: no custom data, no CRCs, its chunking); optionally
    the /joint_states joints in another order (a joint_state_broadcaster's own)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    wr = Writer(dst, version=version, storage_plugin=StoragePlugin.MCAP)
    wr.open()
    conns = {t.name: wr.add_connection(t.name, t.type, typestore=ts, offered_qos_profiles=[to_rosbags(t.qos)])
             for t in T.TOPICS if t.name not in drop}
    # (the 16 joints and the floating root's virtual joints: every name of the state)
    order = np.array([3, 4, 5, 0, 1, 2] + list(range(6, 16)) + [18, 16, 17, 20, 19])[::-1]
    for m in src_msgs:
        if m.topic in drop:
            continue
        msg = m.msg
        if reorder_joints and m.topic == '/joint_states':
            msg = dataclasses.replace(msg, name=[msg.name[i] for i in order], position=msg.position[order],
                                      velocity=msg.velocity[order], effort=msg.effort[order])
        wr.write(conns[m.topic], m.log_time_ns, ts.serialize_cdr(msg, m.type))
    wr.close()
    return dst


def test_third_party_bag_analyses_the_same(model, walk, rep, messages, tmp_path):
    bag = _rewrite_rosbags(messages, tmp_path / 'thirdparty', reorder_joints=True, version=8)
    other = replay(bag, model)
    assert np.array_equal(other.log, rep.log)
    s_stack, s_other = summary_of(rep), summary_of(other)
    _compare_summaries(s_other, s_stack, skip=('case', 'duration_s', 'kpz', 'd'))
    assert s_other['case'] is None and s_other['duration_s'] is None     # run configuration: not recorded
    assert s_other['kpz'] is None and s_stack['kpz'] is not None
    assert s_stack['case'] == 5 and s_stack['duration_s'] == 0.4
    # a bare .mcap file (no metadata.yaml) reads the same
    bare = tmp_path / 'bare.mcap'
    shutil.copy(_mcap(bag), bare)
    assert np.array_equal(replay(bare, model).log, rep.log)


def test_chunk_boundaries_change_nothing(model, tmp_path):
    a = tmp_path / 'big'
    b = tmp_path / 'small'
    synthesize_bag(a, duration_s=0.3, step_time_s=0.05, model=model)
    synthesize_bag(b, duration_s=0.3, step_time_s=0.05, model=model, chunk_size=20_000, compression='lz4')
    seen = []
    ra = replay(a, model)
    rb = replay(b, model, progress=lambda done, total, t: seen.append(done))
    assert rb.read.chunks > 5 * ra.read.chunks
    assert np.array_equal(ra.log, rb.log) and len(ra.log) == 1500
    assert [x.t_ns for x in ra.exchanges] == [x.t_ns for x in rb.exchanges]
    assert seen and seen[-1] == rb.read.file_bytes


# --------------------------------------------------------------------- stability


def test_floquet_of_a_bag_with_a_known_return_map(model, tmp_path):
    lam = [0.7, 0.3 + 0.4j, 0.3 - 0.4j]
    info = synthesize_bag(tmp_path / 'known', duration_s=1.2, step_time_s=0.05, multipliers=lam, model=model,
                          writer='rosbags')
    st = cycle_stability(replay(tmp_path / 'known', model))
    assert st['n_sections'] == info['steps'] >= 20
    # (the transient criterion relative to the cycle size is checked against closed forms in
    # test_stride.py; here: that a bag's sections reach it)
    assert st['transient_steps'] is not None and 0 < st['transient_steps'] < 15
    f = st['floquet']
    assert f['dimension'] == 3
    # the sections follow one map per exchange; the cycle is a stride (two exchanges): its square
    got = np.sort_complex([complex(*m) for m in f['multipliers']])
    assert np.allclose(got, np.sort_complex(np.square(lam)), atol=1e-8)
    assert st['max_multiplier_modulus'] == pytest.approx(0.49, abs=1e-8) and st['stable'] is True
    assert 0 < st['spread'] < 0.5


def test_few_steps_give_no_number_but_a_reason(rep):
    st = cycle_stability(rep)
    assert st['floquet'] is None and st['max_multiplier_modulus'] is None and st['transient_steps'] is None
    assert 'support exchange(s)' in st['reason'] and st['n_sections'] < 5


# --------------------------------------------------------------------- bad input


def test_not_a_bag(tmp_path, capsys):
    junk = tmp_path / 'junk.mcap'
    junk.write_text('hello')
    code, _, err = _cli(capsys, 'analyze', str(junk), '--out', str(tmp_path / 'o'), '--quiet')
    assert code == 1 and 'not an MCAP file' in err
    (tmp_path / 'empty').mkdir()
    code, _, err = _cli(capsys, 'analyze', str(tmp_path / 'empty'), '--out', str(tmp_path / 'o'), '--quiet')
    assert code == 1 and 'no .mcap file' in err
    code, _, err = _cli(capsys, 'analyze', str(tmp_path / 'nothing'), '--quiet')
    assert code == 1 and 'no such file or directory (not a bag)' in err


def test_truncated_bag_is_analysed_up_to_where_it_stops(model, walk, tmp_path, capsys):
    src = _mcap(walk['bag'])
    data = src.read_bytes()
    cut = tmp_path / 'killed.mcap'
    cut.write_bytes(data[:int(len(data) * 0.6)])
    code, out, err = _cli(capsys, 'analyze', str(cut), '--out', str(tmp_path / 'o'), '--no-plots', '--quiet')
    assert code == 3
    assert 'truncated' in err and 'ends inside a chunk at byte' in err
    s = json.loads((tmp_path / 'o' / 'summary.json').read_text())
    info = json.loads((tmp_path / 'o' / 'analysis.json').read_text())
    assert info['read']['truncated'] and info['read']['stopped_at_byte'] < len(data)
    assert 0 < s['simulated_time_s'] < DURATION_NS * 1e-9 and 'truncated' in s['notes'][0]
    # what was read is the run's log, up to where it stopped
    n = info['periods']
    assert n > 100 and np.array_equal(replay(cut, model).log, walk['res'].log[:n, :LOG_COLS])


def test_missing_topics_are_named(model, messages, tmp_path, capsys):
    drop = ('/energy', '/gait/mode')
    topics = {t.name: (t.type, t.qos) for t in T.TOPICS if t.name not in drop}
    with BagRecorder(tmp_path / 'partial', topics) as rec:
        for m in messages:
            if m.topic not in drop:
                rec.write(m.topic, m.msg, m.log_time_ns)
    code, _, err = _cli(capsys, 'analyze', str(tmp_path / 'partial'), '--out', str(tmp_path / 'o'), '--quiet')
    assert code == 1 and '/energy' in err and '/gait/mode' in err
    # the same without metadata.yaml (found while reading)
    with pytest.raises(MissingTopicsError) as ei:
        replay(_mcap(tmp_path / 'partial'), model)
    assert set(ei.value.topics) == set(drop)


# ----------------------------------------------------------------- plots, compare


def test_analyze_plots_and_compare(model, walk, tmp_path, capsys):
    syn = tmp_path / 'synthetic'
    synthesize_bag(syn, duration_s=0.8, step_time_s=0.05, model=model, custom_data={'vla_biped.case': '4'})
    code, out, err = _cli(capsys, 'analyze', str(syn), '--out', str(tmp_path / 'a_syn'), '--quiet')
    assert code == 0, err
    for name in ('phase_portrait.png', 'heights.png', 'power.png', 'gait_timeline.png', 'steps.png',
                 'stick_figures.png', 'cycle.png'):
        assert (tmp_path / 'a_syn' / name).stat().st_size > 1000, name
    assert 'max |Floquet multiplier| 0.' in out
    code, out, err = _cli(capsys, 'analyze', str(walk['bag']), '--out', str(tmp_path / 'a_walk'), '--no-plots',
                          '--quiet')
    assert code == 0
    code, out, err = _cli(capsys, 'compare', str(tmp_path / 'a_syn'), str(tmp_path / 'a_walk'), str(syn),
                          '--out', str(tmp_path / 'cmp'), '--quiet')
    assert code == 0, err
    table = (tmp_path / 'cmp' / 'table.md').read_text().splitlines()
    assert len(table) == 2 + 3 and 'Floquet multiplier' in table[0] and 'power abs [W]' in table[0]
    assert all(line.count(' | ') == table[0].count(' | ') for line in table[2:])
    assert table[2].startswith('| a_syn | 4 |') and table[3].startswith('| a_walk | 5 |')
    rows = (tmp_path / 'cmp' / 'table.csv').read_text().splitlines()
    assert rows[0].startswith('run,case,kpz,d,steps') and len(rows) == 4
    for name in ('power_overlay.png', 'phase_overlay.png'):
        assert (tmp_path / 'cmp' / name).stat().st_size > 1000
    assert out == (tmp_path / 'cmp' / 'table.md').read_text()
    code, _, err = _cli(capsys, 'compare', str(tmp_path / 'a_syn'), str(tmp_path / 'nope'), '--out',
                        str(tmp_path / 'cmp'))
    assert code == 1 and 'nope' in err and 'not a bag' in err
    code, _, err = _cli(capsys, 'compare', str(tmp_path / 'a_syn'), '--labels', 'a,b', '--out', str(tmp_path / 'c'))
    assert code == 2 and '--labels' in err


def test_footsteps_of_one_instant_keep_their_order(model, messages, tmp_path):
    """Two support exchanges at the same instant (a ping-pong): the footsteps keep the order
    the plant published them in (step lengths are successive differences)."""
    from vla_biped.nodes.wire import Wire

    w = Wire()
    extra = [(0.135, -0.19), (-0.135, 1e-14)]
    with BagRecorder(tmp_path / 'pingpong', T.recorded()) as rec:
        for m in messages:
            rec.write(m.topic, m.msg, m.log_time_ns)
            if m.topic == '/joint_states' and m.log_time_ns == 200_000_000:
                for x, y in extra:
                    rec.write('/gait/footstep', w.point_stamped(199_950_000, 'world', (x, y, 0.07)), 200_000_000)
    r = replay(tmp_path / 'pingpong', model)
    assert r.support_positions[-2:] == [y for _x, y in extra]
    s = summary_of(r)
    assert s['steps'] == len(r.footsteps) - 1 and s['step_length_m'] == float(np.mean(np.diff(r.support_positions)))
