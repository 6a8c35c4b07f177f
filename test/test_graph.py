"""The node graph end to end on the embedded runtime: identity with the in-process loop,
the bag (every topic, two readers, determinism), the transforms, and the fault paths."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from biped_control.summary import summarize
from biped_sim.kinematics import forward_kinematics, point_position
from vla_biped.nodes import topics as T
from vla_biped.nodes.controller_node import ControllerNode
from vla_biped.nodes.graph import run_graph
from vla_biped.nodes.recorder_node import parse_urdf_joints
from biped_sim.frames import matrix_from_quat
from vla_biped.ros.recorder import bag_metadata, read_bag, read_truncated_mcap
from biped_sim.tree import Root
from biped_sim.urdf import urdf_string

ROOT = Path(__file__).resolve().parent.parent
WALL = ('wall_time_s', 'real_time_factor')
DURATION_NS = 400_000_000      # 0.4 s: an exchange, tiptoe and slip events with PARAMS


@pytest.fixture(scope='module')
def model(first_guess_model):
    """These scenarios were built on the model card's first guesses (see conftest)."""
    return first_guess_model


def soft_params(model):
    """Case 5 with softer gains: it stays up long enough to exchange support (the paper's
    gains, at this stage of the controller, make the support foot leave the floor at once)."""
    base = control_params(model.config, case=5)
    return dataclasses.replace(base, kp=tuple(k * 0.1 for k in base.kp), d=base.d * 0.5)


def in_process(model, params, duration_ns):
    """The in-process loop, stepped chunk by chunk of one period so that the torque of every
    period can be read (ClosedLoop.run calls progress after every chunk); returns
    (summary without wall fields, log, torques, events).  CHUNK = 1 changes nothing: a chunk
    boundary only syncs the books."""
    out = []
    for chunk in (ClosedLoop.CHUNK, 1):
        loop = ClosedLoop(model, params, duration_ns=duration_ns)
        loop.CHUNK = chunk
        taus = []
        res = loop.run(progress=lambda t: taus.append(loop.core.tau.copy()))
        s = summarize(res.plant, res.log, case=5, kpz=params.kp[2], d=params.d,
                      duration_s=duration_ns / 1e9, wall_time_s=1.0)
        s['vision'] = {'mode': 'ideal'}       # as run_walk adds it (ideal vision)
        out.append((_nowall(s), res.log, np.array(taus), res.plant.events))
    (s0, log0, _, ev0), (s1, log1, taus1, ev1) = out
    assert s0 == s1 and np.array_equal(log0, log1) and ev0 == ev1
    return s1, log1, taus1, ev1


def _nowall(s):
    return {k: v for k, v in s.items() if k not in WALL}


def stamp(msg):
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@pytest.fixture(scope='module')
def run(model, tmp_path_factory):
    out = tmp_path_factory.mktemp('graph')
    params = soft_params(model)
    summary, res = run_graph(model, params, DURATION_NS, out, case=5, keep_torques=True)
    return {'summary': summary, 'res': res, 'params': params, 'out': out,
            'msgs': list(read_bag(res.bag))}


# ------------------------------------------------------------------------ identity


def test_graph_equals_in_process_loop(model, run):
    s_ref, log_ref, tau_ref, ev_ref = in_process(model, run['params'], DURATION_NS)
    res = run['res']
    assert _nowall(run['summary']) == s_ref
    # one event decoder (the plant's): the node graph's events are the loop's, details included
    assert res.plant.events == ev_ref
    assert res.log.shape == log_ref.shape and np.array_equal(res.log, log_ref)
    assert res.torques.shape == tau_ref.shape
    assert np.array_equal(res.torques, tau_ref)          # bitwise, every period
    # the run is not trivial: it lasts and goes through hybrid events (with the controller
    # of this writing: a support exchange, tiptoe, slip and stick, stop hits)
    assert res.log.shape[0] > 500 and len(res.plant.events) >= 3
    # and the bag's commands are those torques (anatomical order)
    cmds = [m.msg.data for m in run['msgs'] if m.topic == T.COMMAND_TOPIC]
    assert len(cmds) == len(tau_ref)
    # the state is one message: its frame_id names the support-rooted tree
    sup = [m.msg for m in run['msgs'] if m.topic == '/joint_states']
    for k in (0, len(cmds) // 2, len(cmds) - 1):
        tree = model.tree(Root(*T.parse_frame(sup[k].header.frame_id)))
        perm = [tree.joint_names.index(n) for n in T.JOINT_NAMES]
        assert np.array_equal(np.asarray(tree.sign)[perm] * cmds[k], tau_ref[k][perm])


def test_graph_equals_in_process_loop_paper_case(model, tmp_path):
    params = control_params(model.config, case=5)
    summary, res = run_graph(model, params, 500_000_000, None, record=False, case=5,
                             keep_torques=True)
    s_ref, log_ref, tau_ref, ev_ref = in_process(model, params, 500_000_000)
    assert res.plant.events == ev_ref
    assert _nowall(summary) == s_ref
    assert np.array_equal(res.log, log_ref) and np.array_equal(res.torques, tau_ref)


def test_head_from_the_vision_node_gives_the_same_torques(model, tmp_path):
    """``head_source: vision`` (the controller waits for the vision node's /head_pose of every
    state: the ground truth then every period) and the default ``state`` (the head point of the
    state, vision off the critical path) give the same torques, bit for bit."""
    params = control_params(model.config, case=5)
    dur = 40_000_000
    runs = {}
    for name, args in (('state', []), ('vision', ['-p', 'controller:head_source:=vision',
                                                  '-p', 'plant:ground_truth_decimation:=1'])):
        summary, res = run_graph(model, params, dur, tmp_path / name, case=5, keep_torques=True,
                                 ros_args=['--ros-args', *args] if args else None,
                                 handle_signals=False)
        assert res.command_timeouts == 0
        counts = res.message_counts
        runs[name] = (res, counts)
    (a, ca), (b, cb) = runs['state'], runs['vision']
    assert np.array_equal(a.torques, b.torques) and np.array_equal(a.log, b.log)
    n = a.log.shape[0]
    assert cb['/head_pose'] == cb['/head_pose/ground_truth'] == n + 1
    assert ca['/head_pose'] == ca['/head_pose/ground_truth'] == n // 50 + 1 + (n % 50 != 0)
    # and the controller did wait for the measurement: with the ground truth decimated it
    # has none for the periods between two samples (the plant reports the missing commands)
    _, res = run_graph(model, params, dur, tmp_path / 'starved', case=5, handle_signals=False,
                       ros_args=['--ros-args', '-p', 'controller:head_source:=vision'])
    assert res.command_timeouts > 0 and res.end_reason == 'controller_lost'


# ------------------------------------------------------------------------ the bag


def test_bag_holds_every_topic_at_its_rate(run):
    res, msgs = run['res'], run['msgs']
    counts = {}
    for m in msgs:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    assert set(counts) == set(T.TOPIC_BY_NAME), 'every documented topic has messages'
    n = res.log.shape[0]            # periods integrated
    for t in T.TOPICS:
        if t.rate == 'step':
            assert counts[t.name] == n + 1, t.name
        elif t.rate == 'control':
            assert counts[t.name] == n, t.name
        elif t.rate == 'once':
            assert counts[t.name] == 1, t.name
    assert counts['/gait/footstep'] == res.plant.steps + 1
    assert counts['/gait/exchange_state'] == res.plant.steps
    assert counts['/contact/left_foot'] == n // 10 + (n % 10 != 0)
    # decimated at the plant's defaults, and the final state (n periods: states 0..n)
    assert counts['/head_pose/ground_truth'] == n // 50 + 1 + (n % 50 != 0)
    assert counts['/head_pose'] == counts['/head_pose/ground_truth']     # ideal vision
    assert counts['/energy'] == n // 500 + 1 + (n % 500 != 0)
    # /clock: every 50 periods, and at each state preceded by an event or on-change message
    # (and at the end): never more than one per period, each at a state's stamp
    clock_t = [m.msg.clock.sec * 10**9 + m.msg.clock.nanosec for m in msgs if m.topic == '/clock']
    state_t = [stamp(m.msg) for m in msgs if m.topic == '/joint_states']
    assert len(set(clock_t)) == len(clock_t) and set(clock_t) <= set(state_t)
    assert set(range(0, n + 1, 50)) <= {t // 200000 for t in clock_t}
    assert n // 50 + 1 <= len(clock_t) < n // 5
    assert clock_t[-1] == res.plant.t_ns
    # an event or on-change message's period has its /clock (the recorder times it by that)
    before_state = {m.log_time_ns for m in msgs
                    if m.topic in ('/gait/mode', '/gait/support_side', '/gait/events', '/gait/footstep')}
    assert before_state and before_state <= set(clock_t)
    meta = bag_metadata(res.bag)
    assert meta['message_count'] == len(msgs) == sum(res.message_counts.values())
    assert meta['storage_identifier'] == 'mcap'
    qos = {t['topic_metadata']['name']: t['topic_metadata']
           for t in meta['topics_with_message_count']}
    assert set(qos) == set(T.TOPIC_BY_NAME)
    for t in T.TOPICS:
        assert qos[t.name]['type'] == t.type
        assert ('transient_local' in str(qos[t.name]['offered_qos_profiles'])) \
            == (t.qos.durability == 'transient_local'), t.name
    # the last /clock is the end of the run; log times are simulated time
    assert max(m.log_time_ns for m in msgs) == res.plant.t_ns
    clocks = [m.msg for m in msgs if m.topic == '/clock']
    assert [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks][0] == 0


def test_rosbags_and_mcap_readers_agree(run):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    bag = run['res'].bag
    with Reader(bag) as r:
        a = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
    mcap_file = next(bag.glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        b = [(ch.topic, m.log_time, bytes(m.data)) for sc, ch, m in reader.iter_messages()]
        schemas = {sc.name: sc.encoding for sc, ch, m in reader.iter_messages()}
    assert sorted(a) == sorted(b) and len(a) == len(run['msgs'])
    assert set(schemas.values()) == {'ros2msg'}
    # and the decoded messages are the same objects' contents
    from vla_biped.ros.messages import typestore
    ts = typestore()
    js = [x for x in b if x[0] == '/joint_states'][5]
    dec = ts.deserialize_cdr(js[2], 'sensor_msgs/msg/JointState')
    assert list(dec.name) == list(T.STATE_JOINT_NAMES)


def test_nodes_and_topics_match_the_table(run):
    res = run['res']
    assert res.nodes == ['/' + n for n in T.NODES]
    assert res.topics == {t.name: t.type for t in sorted(T.TOPICS, key=lambda t: t.name)}


def test_two_runs_give_byte_identical_bags(model, run, tmp_path):
    summary, res = run_graph(model, run['params'], DURATION_NS, tmp_path, case=5)
    from rosbags.rosbag2 import Reader

    def raw(bag):
        with Reader(bag) as r:
            return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    assert raw(res.bag) == raw(run['res'].bag)
    assert _nowall(summary) == _nowall(run['summary'])


def test_bag_state_reproduces_the_summary_quantities(model, run):
    """What issue 6's analysis will do: the summary from recorded messages alone."""
    s, msgs = run['summary'], run['msgs']
    by = {}
    for m in msgs:
        by.setdefault(m.topic, []).append(m)
    energy = by['/energy'][-1].msg
    assert [d.label for d in energy.layout.dim] == list(T.ENERGY_FIELDS)
    e = dict(zip(T.ENERGY_FIELDS, energy.data))
    assert e['input'] == s['input_energy_j'] and e['mechanical'] == s['mechanical_energy_j']
    assert e['initial_mechanical'] == s['initial_mechanical_energy_j']
    assert e['viscous'] == s['viscous_loss_j'] and e['impact'] == s['impact_loss_j']
    feet = [m.msg for m in by['/gait/footstep']]
    assert len(feet) - 1 == s['steps']
    ys = [f.point.y for f in feet]
    # the footsteps are the plant's support placements, and give the summary's step length
    # by its rule (mean of the differences; 0.0 without a step)
    assert ys == [float(y) for y in run['res'].plant.support_positions]
    assert s['step_length_m'] == (float(np.mean(np.diff(ys))) if len(ys) > 1 else 0.0)
    events = [m.msg for m in by['/gait/events']]
    assert sum(ev.name in ('free_slip', 'support_slip') for ev in events) == s['slip_events']
    end = [ev for ev in events if ev.name == 'run_end']
    assert len(end) == 1 and end[0].message == run['res'].end_reason
    # power: efforts of the state at t_k+1 times velocities at t_k (anatomical = tree, sign^2 = 1)
    js = [m.msg for m in by['/joint_states']]
    p_abs = [np.sum(np.abs(js[k + 1].effort * js[k].velocity)) for k in range(len(js) - 1)]
    assert np.isclose(np.mean(p_abs), s['average_power_abs_w'], rtol=1e-12, atol=1e-12)
    # the state at every step is exact: rebuild q and compare with the plant's own log
    log = run['res'].log
    from biped_sim.log import L_Q, L_Q8, L_QD8, L_ROOT
    assert all(list(m.name) == list(T.STATE_JOINT_NAMES) for m in js)
    assert all(np.array_equal(m.effort[16:], np.zeros(5)) for m in js)
    nj = len(T.JOINT_NAMES)
    # the floating root: tree root x/y/z, slip y1 and pivot q1 of the plant's log
    assert np.array_equal(np.array([m.position[nj:nj + 3] for m in js[:len(log)]]), log[:, L_ROOT:L_ROOT + 3])
    assert np.array_equal(np.array([m.position[nj + 3:] for m in js[:len(log)]]), log[:, L_Q:L_Q + 2])
    q8 = [js[k].position[T.JOINT_NAMES.index('waist')] for k in range(len(log))]
    assert np.array_equal(np.array(q8), log[:, L_Q8])
    assert np.array_equal(np.array([js[k].velocity[T.JOINT_NAMES.index('waist')]
                                    for k in range(len(log))]), log[:, L_QD8])
    # the support frame of every state is the plant's (side and pivot of the log)
    from biped_sim.log import L_PIVTOE, L_SIDE
    frames = [T.parse_frame(m.header.frame_id) for m in js[:len(log)]]
    assert [(s == 'right', p == 'toe') for s, p in frames] == \
        [(bool(a), bool(b)) for a, b in log[:, [L_SIDE, L_PIVTOE]]]


def test_tf_agrees_with_forward_kinematics(model, run):
    by = {}
    for m in run['msgs']:
        by.setdefault(m.topic, []).append(m.msg)
    js = {stamp(m): m for m in by['/joint_states']}
    sup = js              # the floating root is in the state message
    moving, fixed = parse_urdf_joints(urdf_string(model))
    static = {ts.child_frame_id: ts for ts in by['/tf_static'][0].transforms}
    assert set(static) == {j['child'] for j in fixed}
    assert by['/robot_description'][0].data == urdf_string(model)
    pelvis_tfs = [m for m in by['/tf'] if m.transforms[0].child_frame_id == 'pelvis']
    link_tfs = {stamp(m.transforms[0]): m for m in by['/tf']
                if m.transforms[0].child_frame_id != 'pelvis'}
    assert len(pelvis_tfs) >= 8 and len(link_tfs) >= 8
    checked = 0
    for m in pelvis_tfs:
        tfm = m.transforms[0]
        t = stamp(tfm)
        assert tfm.header.frame_id == 'world'
        assert t % (50 * 200000) == 0 or t == run['res'].plant.t_ns
        s, j = sup[t], js[t]
        tree = model.tree(Root(*T.parse_frame(s.header.frame_id)))
        q = np.zeros(tree.n)
        for name, a in zip(j.name[:16], j.position[:16]):
            i = tree.joint_names.index(name)
            q[i] = tree.sign[i] * a
        q[0], q[1] = s.position[19], s.position[20]
        W = np.array(s.position[16:19])
        fr = forward_kinematics(tree, q=q, W_p_root=W)
        pel = tree.body_names.index('pelvis')
        tr = tfm.transform.translation
        R = matrix_from_quat((tfm.transform.rotation.x, tfm.transform.rotation.y,
                              tfm.transform.rotation.z, tfm.transform.rotation.w))
        assert np.allclose([tr.x, tr.y, tr.z], fr.W_com[pel], atol=1e-12)
        assert np.allclose(R, fr.W_R[pel], atol=1e-12)
        # the URDF chain a viewer composes: world -> pelvis -> ... -> point frames
        if t in link_tfs:
            poses = {'pelvis': (R, np.array([tr.x, tr.y, tr.z]))}
            edges = {x.child_frame_id: x for x in link_tfs[t].transforms}
            edges.update(static)
            while len(poses) < len(edges) + 1:
                for child, x in edges.items():
                    par = x.header.frame_id
                    if child in poses or par not in poses:
                        continue
                    Rp, pp = poses[par]
                    v, r = x.transform.translation, x.transform.rotation
                    poses[child] = (Rp @ matrix_from_quat((r.x, r.y, r.z, r.w)),
                                    pp + Rp @ np.array([v.x, v.y, v.z]))
            for point in ('head_top', 'left_toe', 'right_heel', 'head_centre'):
                want = point_position(tree, q=q, point=point, W_p_root=W)
                assert np.allclose(poses[point][1], want, atol=1e-9), (t, point)
            checked += 1
    assert checked >= 8


# ------------------------------------------------------------------------ faults


class SilentController(ControllerNode):
    """A controller that stops answering at 50 ms."""

    def _command(self, t, js, head):
        if t < 50_000_000:
            super()._command(t, js, head)


@pytest.mark.parametrize('policy', ['zero', 'hold'])
def test_silent_controller_timeout_policy(model, tmp_path, policy):
    summary, res = run_graph(model, soft_params(model), 200_000_000, tmp_path, case=5,
                             node_classes={'controller': SilentController}, keep_torques=True,
                             plant_parameters={'max_missed_commands': 5, 'timeout_policy': policy})
    silent_from = 50_000_000 // 200_000
    assert res.command_timeouts == 5 and res.end_reason == 'controller_lost'
    assert res.log.shape[0] == silent_from + 4     # 4 periods under the policy, then it ended
    after = res.torques[silent_from:]
    if policy == 'zero':
        assert not after.any()
    else:
        assert all(np.array_equal(a, res.torques[silent_from - 1]) for a in after)
    assert any('5 command timeout(s)' in n and 'controller lost' in n for n in summary['notes'])
    msgs = list(read_bag(res.bag))            # the bag was finished
    ev = [m.msg for m in msgs if m.topic == '/gait/events']
    timeouts = [e for e in ev if e.name == 'command_timeout']
    assert len(timeouts) == 5 and all(e.level == 1 for e in timeouts)
    assert dict((kv.key, kv.value) for kv in timeouts[0].values)['policy'] == policy
    assert ev[-1].name == 'run_end' and ev[-1].message == 'controller_lost'


SCRIPT = textwrap.dedent('''
    import dataclasses, sys, time
    from pathlib import Path
    from biped_sim.model import load
    from biped_control.params import control_params
    from biped_control.walk import write_outputs
    from vla_biped.nodes.graph import run_graph
    from vla_biped.nodes.plant_node import PlantNode

    hold = sys.argv[2] == 'hold'

    class Marked(PlantNode):
        def publish_state(self, final=None):
            super().publish_state(final)
            if self.t_ns == 40_000_000:
                print('RUNNING', flush=True)
            if hold and self.t_ns == 100_000_000:
                # mid-run, chunks written: wait here for the SIGKILL, so the run cannot
                # finish first however loaded the machine is
                print('HOLDING', flush=True)
                time.sleep(3600)

    out = Path(sys.argv[1])
    m = load()
    base = control_params(m.config, case=5)
    p = dataclasses.replace(base, kp=tuple(k * 0.1 for k in base.kp), d=base.d * 0.5)
    summary, res = run_graph(m, p, 3_000_000_000, out, case=5, node_classes={'plant': Marked},
                             ros_args=['--ros-args', '-p', 'recorder:flush_interval_s:=0.01'])
    write_outputs(out, summary, res, plots_on=False)
    print('DONE', flush=True)
''')


def _start(tmp_path, name, mode='run'):
    out = tmp_path / name
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, '-c', SCRIPT, str(out), mode], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    return p, out


def _wait_running(p, timeout=120, mark='RUNNING'):
    t0 = time.monotonic()
    for line in p.stdout:
        if line.strip() == mark:
            return
        assert time.monotonic() - t0 < timeout
    raise AssertionError(f'the run did not start: {p.stderr.read()[-2000:]}')


def test_ctrl_c_and_sigkill_mid_run(tmp_path):
    """SIGINT: the run stops at the next period, the bag is finished (it opens), the summary
    is written and says so.  SIGKILL: the chunks written so far can still be read."""
    p_int, out_int = _start(tmp_path, 'sigint')
    p_kill, out_kill = _start(tmp_path, 'sigkill', 'hold')
    try:
        _wait_running(p_int)
        p_int.send_signal(signal.SIGINT)
        _wait_running(p_kill, mark='HOLDING')    # it waits there for the kill
        p_kill.kill()
        rest, err = p_int.communicate(timeout=120)
        assert p_int.returncode == 0, err[-3000:]
        assert 'DONE' in rest
        p_kill.wait(timeout=30)
    finally:
        for p in (p_int, p_kill):
            if p.poll() is None:
                p.kill()
    summary = json.loads((out_int / 'summary.json').read_text())
    assert summary['interrupted'] is True
    assert any('interrupted (SIGINT)' in n for n in summary['notes'])
    assert 0.04 <= summary['simulated_time_s'] < 3.0
    msgs = list(read_bag(out_int / 'bag'))
    ev = [m.msg for m in msgs if m.topic == '/gait/events']
    assert ev[-1].name == 'run_end' and ev[-1].message == 'interrupted'
    assert max(m.log_time_ns for m in msgs) == round(summary['simulated_time_s'] * 1e9)
    # killed: no metadata.yaml, no footer, but whole chunks up to the kill
    bag = out_kill / 'bag'
    assert not (bag / 'metadata.yaml').exists()
    tr = read_truncated_mcap(bag)
    assert tr.truncated and tr.chunks >= 2 and tr.error is None
    assert set(tr.topics) == set(T.TOPIC_BY_NAME)
    times = [m.log_time_ns for m in tr.messages if m.topic == '/clock']
    assert times[0] == 0 and times[-1] >= 40_000_000
    assert times == sorted(times)
