"""The bag of the compiled loop (``biped walk``'s default) against the node graph's bag.

``vla_biped.nodes.loop_bag.write_loop_bag`` writes, after a traced ``ClosedLoop`` run, the
messages the node graph would have sent; the node graph (``run_graph``, embedded runtime)
records them as they are sent.  Compared here message for message on every topic -- log
times and decoded fields -- for a walk with support exchanges and for a fall, and the
metadata of the two bags entry for entry.  The trace must not change the run.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_control.walk import WalkSpec, run_walk
from biped_vision.simulated import VisionSettings
from support.bags import differences, read_topics
from vla_biped.nodes import topics as T
from vla_biped.nodes.graph import walk_graph
from vla_biped.nodes.loop_bag import book_every, write_loop_bag
from vla_biped.ros import RosRuntimeError


def _both(cfg, spec, tmp_path):
    """(graph summary, graph bag, loop summary, loop result, loop bag) of one WalkSpec."""
    gs, gres = walk_graph(spec, cfg=cfg, out_dir=tmp_path / 'graph', handle_signals=False)
    ls, lres = run_walk(spec, cfg=cfg, trace=True, book_every=book_every())
    bag = tmp_path / 'loop' / 'bag'
    params = control_params(cfg, case=spec.case, kpz=spec.kpz, d=spec.d)
    lb = write_loop_bag(lres, params=params, bag_path=bag, case=spec.case, duration_s=spec.duration_s)
    assert lb.path == bag and lb.cut_at_ns is None
    return gs, gres.bag, ls, lres, bag, lb.message_counts


def _metadata(bag):
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


@pytest.fixture(scope='module')
def walk(model, tmp_path_factory):
    # case 4 exchanges support for the first time after about 1.5 s
    return _both(model.config, WalkSpec(case=4, duration_s=2.0), tmp_path_factory.mktemp('loopbag'))


def test_the_loop_bag_is_the_graph_bag_message_for_message(walk):
    gs, gbag, ls, res, lbag, counts = walk
    a, b = read_topics(gbag), read_topics(lbag)
    assert differences(a, b, T.TOPIC_BY_NAME) == []
    # the run has what makes the bag hard: an exchange, contact events, footsteps
    assert len(b['/gait/exchange_state']) >= 1 and len(b['/gait/footstep']) >= 2
    assert len(b['/gait/events']) > 100
    assert len(b['/joint_states']) == int(2.0 / 2e-4) + 1
    assert counts == {name: len(b[name]) for name in T.TOPIC_BY_NAME}
    # the same bag metadata: topics, QoS, counts, times, custom data (case, gains, ...)
    assert _metadata(gbag) == _metadata(lbag)


def test_a_bag_written_while_the_loop_runs_is_the_same_bag(model, walk, tmp_path):
    """BagFollower (what biped walk uses): the bag written by a thread following the run."""
    from vla_biped.nodes.loop_bag import walk_with_bag

    gs, gbag = walk[0], walk[1]
    s, res, follower = walk_with_bag(WalkSpec(case=4, duration_s=2.0), cfg=model.config, bag_path=tmp_path / 'bag')
    lb = follower.finish(res)
    assert lb.cut_at_ns is None
    assert differences(read_topics(gbag), read_topics(lb.path), T.TOPIC_BY_NAME) == []
    assert _metadata(gbag) == _metadata(lb.path)
    import sys
    assert sys.getswitchinterval() == 0.005          # restored


def test_the_loop_bag_of_a_fall(model, tmp_path):
    spec = WalkSpec(case=None, kpz=0.0, d=0.0, duration_s=1.0)
    gs, gbag, ls, res, lbag, _ = _both(model.config, spec, tmp_path)
    assert gs['fell'] and ls['fell'] and gs['fall_time_s'] == ls['fall_time_s']
    b = read_topics(lbag)
    assert differences(read_topics(gbag), b, T.TOPIC_BY_NAME) == []
    last = b['/gait/events'][-1][1]
    assert last.name == 'run_end' and last.message == 'fall'


def test_the_traced_plant_publishes_the_plant_s_points_to_the_bit(model):
    """The loop's bag replays the plant's states; the points it publishes (the footsteps'
    ankles) must be the node graph's numbers, so TracedPlant computes them with the plant's
    own arithmetic (the compiled frames), not the readable kinematics."""
    from biped_sim.kinematics import point_position
    from vla_biped.nodes.loop_bag import TracedPlant
    params = control_params(model.config, case=4)
    res = ClosedLoop(model, params, duration_ns=1_700_000_000, trace=True, book_every=37).run()
    tp = TracedPlant.of(res).at(len(res.log))            # the last state: the plant's own
    for name in ('left_ankle', 'right_ankle', 'head_top'):
        got, want = tp.point(name), res.plant.point(name)
        assert np.array_equal(got, want)
        # and both are the readable kinematics' point to rounding
        ref = point_position(res.plant.tree, q=res.plant.q, point=name, W_p_root=res.plant.W_p_root)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)


def test_the_trace_does_not_change_the_run(model):
    params = control_params(model.config, case=4)
    plain = ClosedLoop(model, params, duration_ns=1_700_000_000).run()
    traced = ClosedLoop(model, params, duration_ns=1_700_000_000, trace=True, book_every=37).run()
    assert np.array_equal(plain.log, traced.log)
    assert np.array_equal(plain.plant.q, traced.plant.q) and np.array_equal(plain.plant.qd, traced.plant.qd)
    assert plain.plant.books == traced.plant.books
    assert [(e.t_ns, e.kind) for e in plain.plant.events] == [(e.t_ns, e.kind) for e in traced.plant.events]
    tr = traced.trace
    # the books at every 37th state and at the last; events counted per state, never fewer
    assert set(tr.books) == set(range(0, len(traced.log) + 1, 37)) | {len(traced.log)}
    assert tr.state_events[-1] == len(traced.plant.events)
    assert np.all(np.diff(tr.state_events) >= 0)
    # the trace's rates and torques are the log's own where the log has them (q8, power)
    from biped_control.loop import TR_QD, TR_TAU
    from biped_sim.log import L_PIN, L_QD8
    assert np.array_equal(tr.rows[:, TR_QD + 8], traced.log[:, L_QD8])
    power = np.sum(tr.rows[:, TR_TAU:TR_TAU + 18] * tr.rows[:, TR_QD:TR_QD + 18], axis=1)
    assert np.allclose(power, traced.log[:, L_PIN], rtol=1e-12, atol=1e-9)


def test_an_interrupted_loop_bag_ends_like_the_graph_s(model, tmp_path):
    params = control_params(model.config, case=4)
    calls = {'n': 0}

    def stop():
        calls['n'] += 1
        return calls['n'] > 2
    loop = ClosedLoop(model, params, duration_ns=5_000_000_000, trace=True, book_every=book_every())
    res = loop.run(stop_requested=stop)
    assert res.interrupted
    bag = tmp_path / 'bag'
    write_loop_bag(res, params=params, bag_path=bag, case=4, duration_s=5.0)
    b = read_topics(bag)
    t_end = res.plant.t_ns
    ev = b['/gait/events'][-1]
    assert ev[1].name == 'run_end' and ev[1].message == 'interrupted' and ev[0] == t_end
    # what PlantNode.end_run sends: the end on /clock, the final books
    assert b['/clock'][-1][0] == t_end and b['/energy'][-1][0] == t_end
    assert b['/joint_states'][-1][0] == t_end
    # the final books are the plant's
    e = dict(zip(T.ENERGY_FIELDS, b['/energy'][-1][1].data))
    assert e['input'] == res.plant.books.input


def test_a_stopped_writing_cuts_the_bag_where_it_was(model, tmp_path):
    params = control_params(model.config, case=4)
    res = ClosedLoop(model, params, duration_ns=1_000_000_000, trace=True, book_every=book_every()).run()
    asked = {'n': 0}

    def stop():
        asked['n'] += 1
        return asked['n'] >= 2           # asked at state 1000, then 2000
    lb = write_loop_bag(res, params=params, bag_path=tmp_path / 'bag', case=4, duration_s=1.0,
                        stop_requested=stop)
    assert lb.cut_at_ns == 1999 * 200_000
    b = read_topics(lb.path)
    assert b['/joint_states'][-1][0] == lb.cut_at_ns and len(b['/joint_states']) == 2000
    assert lb.message_counts['/joint_states'] == 2000
    assert not [m for _, m in b['/gait/events'] if m.name == 'run_end']


def test_bad_uses_are_clear_errors(model, tmp_path):
    params = control_params(model.config, case=4)
    res = ClosedLoop(model, params, duration_ns=1_000_000).run()
    with pytest.raises(RosRuntimeError, match='trace=True'):
        write_loop_bag(res, params=params, bag_path=tmp_path / 'a', duration_s=0.001)
    good = ClosedLoop(model, params, duration_ns=1_000_000, trace=True, book_every=book_every()).run()
    write_loop_bag(good, params=params, bag_path=tmp_path / 'b', duration_s=0.001)
    traced = ClosedLoop(model, params, duration_ns=1_000_000, trace=True, book_every=7).run()
    with pytest.raises(RosRuntimeError, match='energy_decimation is 500'):
        write_loop_bag(traced, params=params, bag_path=tmp_path / 'b', duration_s=0.001)
    # the refused run left the previous bag as it was
    assert (tmp_path / 'b' / 'metadata.yaml').exists() and len(read_topics(tmp_path / 'b')['/joint_states']) == 6
    with pytest.raises(ValueError, match='ideal vision'):
        ClosedLoop(model, params, duration_ns=1_000_000, trace=True, vision=VisionSettings(mode='camera'))
    with pytest.raises(ValueError, match='book_every'):
        ClosedLoop(model, params, duration_ns=1_000_000, trace=True, book_every=0)


def test_biped_walk_writes_the_loop_bag_and_analyze_reads_it(tmp_path, capsys):
    from vla_biped.cli import main

    out = tmp_path / 'w'
    assert main(['walk', '--case', '4', '--duration', '0.3', '--no-plots', '--out', str(out)]) == 0
    err = capsys.readouterr().err
    assert 'bag: ' in err and 'messages on 17 topics' in err
    s = json.loads((out / 'summary.json').read_text())
    assert main(['analyze', str(out / 'bag'), '--out', str(tmp_path / 'an'), '--no-plots']) == 0
    capsys.readouterr()
    a = json.loads((tmp_path / 'an' / 'summary.json').read_text())
    for k in ('steps', 'input_energy_j', 'forward_progress_m', 'simulated_time_s', 'fell'):
        assert a[k] == s[k], k
    # --graph: the node graph itself, the same bag
    assert main(['walk', '--case', '4', '--duration', '0.3', '--no-plots', '--graph', '--out', str(tmp_path / 'g')]) == 0
    capsys.readouterr()
    assert differences(read_topics(tmp_path / 'g' / 'bag'), read_topics(out / 'bag'), T.TOPIC_BY_NAME) == []
    assert main(['walk', '--no-bag', '--graph', '--out', str(tmp_path / 'x')]) == 2
    assert '--graph records a bag' in capsys.readouterr().err


def test_dataclass_fields_of_the_trace(model):
    """The trace's exchange records carry the old root and the period's torque."""
    res = ClosedLoop(model, control_params(model.config, case=4), duration_ns=1_700_000_000, trace=True).run()
    ex = res.trace.exchanges
    assert len(ex) == len(res.exchanges) >= 1
    for x, y in zip(ex, res.exchanges):
        assert x.t_ns == y.t_ns and x.root.side == y.side and np.array_equal(x.q, y.q)
        assert x.period_t_ns <= x.t_ns < x.period_t_ns + 200_000
        assert dataclasses.is_dataclass(x) and x.tau.shape == (18,)


def test_ctrl_c_during_biped_walk_finishes_run_report_and_bag(tmp_path):
    """SIGINT while the loop runs: the run ends at the next chunk (interrupted), then its bag
    is written to the end of the run, with the plant's run_end interrupted."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / 'w'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    p = subprocess.Popen([sys.executable, '-m', 'vla_biped', 'walk', '--duration', '60', '--no-plots',
                          '--out', str(out)], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        for line in p.stderr:
            if 'real-time factor' in line:      # the loop is running (5 s simulated)
                p.send_signal(signal.SIGINT)
                break
        rest, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-3000:]
    s = json.loads((out / 'summary.json').read_text())
    assert s['interrupted'] is True and 5.0 <= s['simulated_time_s'] < 60.0
    b = read_topics(out / 'bag')
    ev = b['/gait/events'][-1]
    assert ev[1].name == 'run_end' and ev[1].message == 'interrupted'
    assert ev[0] == b['/joint_states'][-1][0] == round(s['simulated_time_s'] * 1e9)


def _raw(bag, topics):
    from mcap.reader import make_reader

    out = {t: [] for t in topics}
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            for _, ch, m in make_reader(fh).iter_messages(topics=list(topics), log_time_order=False):
                out[ch.topic].append((m.log_time, m.publish_time, m.sequence, bytes(m.data)))
    return out


def test_the_state_and_command_are_the_graph_s_byte_for_byte(walk):
    """Most periods' state and command go to the bag as CDR without the embedded publish
    (``PlantNode.state_only``): their bytes, times and sequence numbers are the graph's."""
    gs, gbag, ls, res, lbag, counts = walk
    topics = ('/joint_states', T.COMMAND_TOPIC)
    a, b = _raw(gbag, topics), _raw(lbag, topics)
    for t in topics:
        assert len(a[t]) == len(b[t]) > 10000 // 2
        assert a[t] == b[t], t
