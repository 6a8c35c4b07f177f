"""The node graph on real ROS 2: four rclpy processes over Fast DDS on loopback.

Runs where rclpy imports (it does in CI: requirements.txt installs ros-jazzy-rclpy).  One
short walk (0.2 s, case 4) through ``biped launch``'s launcher -- plant, vision, controller
and recorder, each its own process with ``--ros-args --params-file config/params.yaml`` --
against the same run in process: every message of every topic of the table recorded, the
same log times and decoded messages as the in-process bag, the commands bit-identical to
the in-process loop's torques, the bag readable by rosbags, mcap and ``biped analyze`` with
the in-process summary.  DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)
in a ROS_DOMAIN_ID of this test run's own.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from support.bags import read_topics as read
from vla_biped.ros.runtime import rclpy_importable

pytestmark = pytest.mark.skipif(not rclpy_importable(), reason='rclpy is not installed')

from biped_control.loop import ClosedLoop  # noqa: E402
from biped_control.params import control_params  # noqa: E402
from biped_control.walk import WalkSpec  # noqa: E402
from vla_biped.nodes import topics as T  # noqa: E402
from vla_biped.nodes.graph import default_params_file, walk_graph  # noqa: E402
from vla_biped.nodes.launcher import Launch  # noqa: E402
from biped_sim.tree import Root  # noqa: E402

DURATION_S = 0.2
CASE = 4
WALL = ('wall_time_s', 'real_time_factor')


def dds_env():
    """DDS on loopback, in a domain of this test run (pid-derived: parallel runs on one
    machine do not hear each other)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(10 + os.getpid() % 90)
    return env


def custom_data(spec, params):
    return {'vla_biped.case': str(spec.case), 'vla_biped.duration_s': repr(spec.duration_s),
            'vla_biped.kpz': repr(params.kp[2]), 'vla_biped.d': repr(params.d)}


def launch_run(out: Path, spec, params, *, extra=(), on_line=None, late_recorder=False, node_extra=None):
    """The four processes for ``spec``; returns (exit status, output lines).  ``extra``:
    more plant arguments; ``node_extra``: more arguments per node name.
    ``late_recorder``: the recorder starts only once the plant has reported from its
    constructor, so that the run is lossless only if the start handshake waits for it."""
    lines = []
    holder = {}

    def seen(node, line):
        lines.append((node, line))
        if late_recorder and node == 'plant' and 'recorder' not in holder['launch'].procs:
            holder['launch'].start(['recorder'])
        if on_line is not None:
            on_line(node, line)
    meta = '[' + ', '.join(f'"{k}={v}"' for k, v in custom_data(spec, params).items()) + ']'
    node_args = {'plant': ['-p', f'plant:duration_s:={spec.duration_s!r}', *extra],
                 'recorder': ['-p', f'recorder:bag_path:={out / "bag"}', '-p', f'recorder:metadata:={meta}']}
    for node, more in (node_extra or {}).items():
        node_args[node] = node_args.get(node, []) + list(more)
    launch = Launch(default_params_file(), env=dds_env(), cwd=out, on_line=seen,
                    out=open(os.devnull, 'w'), node_args=node_args)
    holder['launch'] = launch
    first = ['vision', 'controller', 'plant'] if late_recorder else None
    return launch.run(first), lines


def in_process_torques(model, params, duration_ns):
    """The in-process loop's torque of every period (tree order)."""
    loop = ClosedLoop(model, params, duration_ns=duration_ns)
    loop.CHUNK = 1
    taus = []
    res = loop.run(progress=lambda t: taus.append(loop.core.tau.copy()))
    return np.array(taus), res


@pytest.fixture(scope='module')
def dds(model, tmp_path_factory):
    out = tmp_path_factory.mktemp('dds')
    spec = WalkSpec(case=CASE, duration_s=DURATION_S)
    params = control_params(model.config, case=CASE)
    # the same run in process (it also loads the compiled code the processes then use)
    ref_summary, ref = walk_graph(spec, cfg=model.config, out_dir=out / 'ref', keep_torques=True,
                                  handle_signals=False)
    t0 = time.monotonic()
    # the recorder last: nothing may be lost all the same (the start handshake)
    status, lines = launch_run(out, spec, params, late_recorder=True)
    return {'status': status, 'lines': lines, 'bag': out / 'bag', 'ref': ref,
            'ref_summary': ref_summary, 'spec': spec, 'params': params, 'out': out,
            'wall': time.monotonic() - t0, 'real': read(out / 'bag'), 'refmsgs': read(ref.bag)}


def test_four_processes_run_the_walk(dds):
    plant = [line for node, line in dds['lines'] if node == 'plant']
    assert dds['status'] == 0, '\n'.join(f'[{n}] {l}' for n, l in dds['lines'][-30:])
    assert any('every subscriber matched' in line for line in plant), plant
    assert any('run ended (duration) at t = 0.2000 s' in line for line in plant), plant
    # most periods took the plant's fast path (PlantNode._quiet_period), which the bag and
    # bit-identity checks below then cover: not the periods with decimated topics due or
    # events (the free foot's scuffing), nor the first
    import re
    fast = [re.search(r'(\d+) of (\d+) periods on the fast path', line) for line in plant]
    quiet, total = next((int(m.group(1)), int(m.group(2))) for m in fast if m)
    assert total == 1000 and 0.5 * total < quiet < total
    # lockstep from the first period: no command ever came late
    assert not any('no torque command' in line for line in plant), plant
    # every node found the readers it waits for (none started on its startup timeout)
    assert not any('without a complete graph' in line for _, line in dds['lines']), dds['lines']
    assert {n for n, _ in dds['lines']} == {'plant', 'vision', 'controller', 'recorder'}


def test_every_message_of_every_topic_is_recorded(dds):
    real, ref = dds['real'], dds['refmsgs']
    # every count is checked before the test fails, so that a failure names every topic off
    off = {name: (len(real[name]), len(ref[name])) for name in T.TOPIC_BY_NAME
           if len(real[name]) != len(ref[name])}
    assert not off, f'(recorded, in process) counts that differ: {off}'
    # a 0.2 s walk has no support exchange (the first comes after more than 1.5 s of case
    # 4): every other topic carries messages
    assert [n for n in T.TOPIC_BY_NAME if not real[n]] == ['/gait/exchange_state']
    # every topic is in the bag (its channel, even when empty), and the counts the bag's
    # metadata reports are what it holds
    import yaml
    meta = yaml.safe_load((dds['bag'] / 'metadata.yaml').read_text())
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['rosbag2_bagfile_information']['topics_with_message_count']}
    assert counts == {name: len(real[name]) for name in T.TOPIC_BY_NAME}


def test_log_times_and_messages_equal_the_in_process_bag(dds):
    real, ref = dds['real'], dds['refmsgs']
    for name in T.TOPIC_BY_NAME:
        assert [t for t, _ in real[name]] == [t for t, _ in ref[name]], name
        # decoded field by field (repr of the dataclasses: floats exactly)
        assert [repr(m) for _, m in real[name]] == [repr(m) for _, m in ref[name]], name
    # log time = sim time: /clock's log time is its own stamp
    assert all(t == m.clock.sec * 10**9 + m.clock.nanosec for t, m in real['/clock'])


def test_joint_states_and_torques_bit_identical_to_the_in_process_loop(model, dds):
    taus, res = in_process_torques(model, dds['params'], int(DURATION_S * 1e9))
    real = dds['real']
    cmds = [m.data for _, m in real[T.COMMAND_TOPIC]]
    js = [m for _, m in real['/joint_states']]
    sup = js          # the full state: its frame_id names the support-rooted tree
    assert len(cmds) == len(taus) == len(js) - 1
    for k in range(len(cmds)):
        tree = model.tree(Root(*T.parse_frame(sup[k].header.frame_id)))
        perm = [tree.joint_names.index(n) for n in T.JOINT_NAMES]
        sgn = np.asarray(tree.sign)[perm]
        assert np.array_equal(sgn * cmds[k], taus[k][perm]), k
        # effort of the next state = the torque applied over the period
        assert np.array_equal(js[k + 1].effort[:16], cmds[k]), k
        assert not np.any(js[k + 1].effort[16:]), k      # the virtual joints carry no torque
    # the final state is the in-process plant's, bit for bit
    pl = res.plant
    tree = pl.tree
    perm = [tree.joint_names.index(n) for n in T.JOINT_NAMES]
    sgn = np.asarray(tree.sign)[perm]
    assert np.array_equal(js[-1].position[:16], sgn * pl.q[perm])
    assert np.array_equal(js[-1].velocity[:16], sgn * pl.qd[perm])
    W = pl.W_p_root
    assert np.array_equal(js[-1].position[16:], [W[0], W[1], W[2], pl.q[0], pl.q[1]])
    assert js[-1].header.frame_id == T.frame_of(pl.root.side, pl.root.pivot)


def test_bag_read_by_mcap(dds):
    from mcap.reader import make_reader

    mcap_file = next(dds['bag'].glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        msgs = [(ch.topic, m.log_time) for _, ch, m in reader.iter_messages()]
        encodings = {sc.encoding for sc in reader.get_summary().schemas.values()}
    real = dds['real']
    assert sorted(msgs) == sorted((n, t) for n, v in real.items() for t, _ in v)
    assert encodings == {'ros2msg'}


def test_biped_analyze_gives_the_in_process_summary(model, dds, tmp_path):
    from vla_biped.analysis.replay import replay
    from vla_biped.analysis.report import summary_of

    got = summary_of(replay(dds['bag'], model))
    want = dds['ref_summary']
    for k, v in want.items():
        if k in WALL or k in ('notes', 'vision'):
            continue
        assert got[k] == v, (k, got[k], v)
    assert got['simulated_time_s'] == DURATION_S


def test_camera_vision_over_dds_is_lockstep(model, tmp_path):
    """Camera vision (the vision node estimates the head pose from simulated images, the
    controller uses the newest estimate): the vision node is off the lockstep, so the
    controller waits for every image due (released before the period) -- the run over DDS
    is the embedded one, message for message, estimates and commands alike."""
    from biped_vision.simulated import VisionSettings
    from support.bags import differences

    spec = WalkSpec(case=CASE, duration_s=0.3, vision=VisionSettings(mode='camera'))
    params = control_params(model.config, case=CASE)
    _, ref = walk_graph(spec, cfg=model.config, out_dir=tmp_path / 'ref', handle_signals=False)
    out = tmp_path / 'dds'
    out.mkdir()
    status, lines = launch_run(out, spec, params, node_extra={
        'vision': ['-p', 'vision:mode:=camera'], 'controller': ['-p', 'controller:head_source:=estimate']})
    plant = [line for node, line in lines if node == 'plant']
    assert status == 0, '\n'.join(f'[{n}] {l}' for n, l in lines[-30:])
    assert not any('no torque command' in line for line in plant), plant
    real, want = read(out / 'bag'), read(ref.bag)
    # 100 Hz frames released 20 ms after their image: 29 in 0.3 s, each answered
    assert len(want['/head_pose']) + sum(m.name == 'frame_lost' for _, m in want['/head_pose/status']) == 29
    assert differences(real, want, T.TOPIC_BY_NAME) == []


def test_a_recorder_of_some_topics_does_not_hold_the_start_up(model, dds, tmp_path):
    """recorder:topics names a subset: the bag has those (every message), and the start
    handshake completes at once (the recorder still subscribes to every topic)."""
    spec, params = dds['spec'], dds['params']
    keep = ['/clock', '/joint_states', '/gait/events']
    status, lines = launch_run(tmp_path, spec, params, node_extra={
        'recorder': ['-p', f'recorder:topics:=[{", ".join(keep)}]']})
    assert status == 0, '\n'.join(f'[{n}] {l}' for n, l in lines[-30:])
    assert not any('without a complete graph' in line for _, line in lines), lines
    real, ref = read(tmp_path / 'bag'), dds['refmsgs']
    assert sorted(real) == sorted(keep)
    for name in keep:
        assert [t for t, _ in real[name]] == [t for t, _ in ref[name]], name


def test_a_recorder_reading_the_lockstep_directly_writes_the_same_bag(model, dds, tmp_path):
    """recorder:lockstep_batches false (a graph whose writers send no batches): the recorder
    reads /joint_states and the command itself, and the bag is the same."""
    spec, params = dds['spec'], dds['params']
    status, lines = launch_run(tmp_path, spec, params, node_extra={
        'recorder': ['-p', 'recorder:lockstep_batches:=false']})
    assert status == 0, '\n'.join(f'[{n}] {l}' for n, l in lines[-30:])
    real, ref = read(tmp_path / 'bag'), dds['refmsgs']
    for name in T.TOPIC_BY_NAME:
        assert [t for t, _ in real[name]] == [t for t, _ in ref[name]], name
        assert [repr(m) for _, m in real[name]] == [repr(m) for _, m in ref[name]], name


def _children_of(pid, needle):
    out = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text().split()
            cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if int(stat[3]) == pid and needle in cmd:
            out.append(int(d.name))
    return out


def test_inspect_the_live_graph_then_ctrl_c(model, tmp_path):
    """On a running graph: ``biped topic hz /joint_states`` reports the rate, ``biped node
    list`` / ``topic info`` / ``topic list`` answer from the graph.  Then Ctrl-C (SIGINT to
    the plant once the inspection is done -- an event of the run, not a sleep): every
    process stops, the plant reports the run interrupted and exits 130, the bag is
    finished and analyses up to where the plant stopped."""
    spec = WalkSpec(case=CASE, duration_s=30.0)
    params = control_params(model.config, case=CASE)
    started = threading.Event()
    result = {}

    def on_line(node, line):
        if node == 'plant' and 'starting t = 0' in line:
            started.set()
    th = threading.Thread(target=lambda: result.update(out=launch_run(
        tmp_path, spec, params, on_line=on_line)))
    th.start()
    plants = []
    try:
        assert started.wait(120), 'the plant did not start'
        env = dds_env()
        biped = [sys.executable, '-m', 'vla_biped']
        # (discovery windows of 8 s: on 2 cores shared by four node processes and four inspectors a
        # participant's announcement can take longer than 3 s, and /plant was once missed)
        cmds = {'hz': ['topic', 'hz', '/joint_states', '-n', '2', '-w', '1', '--discovery', '8'],
                'nodes': ['node', 'list', '--discovery', '8'], 'info': ['topic', 'info', '/joint_states', '--discovery', '8'],
                'list': ['topic', 'list', '-t', '--discovery', '8']}
        for _attempt in range(3):
            # discovery over DDS is best effort in time: on loaded cores an inspector may
            # still miss an endpoint, so it is asked again (as a user would), at most 3 times
            procs = {k: subprocess.Popen(biped + v, env=env, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True)
                     for k, v in cmds.items()}
            got = {k: p.communicate(timeout=60) + (p.returncode,) for k, p in procs.items()}
            if (set(got['nodes'][0].split()) >= {'/plant', '/vision', '/controller', '/recorder'}
                    and 'Publisher count: 1' in got['info'][0] and got['hz'][2] == 0):
                break
    finally:
        plants = _children_of(os.getpid(), 'vla_biped.nodes.plant_node')
        for p in plants:
            os.kill(p, signal.SIGINT)
        th.join(120)
    assert len(plants) == 1 and not th.is_alive()
    for k, (out, err, code) in got.items():
        assert code == 0, (k, err)
    rates = [float(line.split(':')[1]) for line in got['hz'][0].splitlines()
             if line.startswith('average rate')]
    assert len(rates) == 2 and all(r > 0 for r in rates), got['hz'][0]
    assert set(got['nodes'][0].split()) >= {'/plant', '/vision', '/controller', '/recorder'}
    assert 'Type: sensor_msgs/msg/JointState' in got['info'][0]
    assert 'Publisher count: 1' in got['info'][0]
    assert '/joint_states [sensor_msgs/msg/JointState]' in got['list'][0]

    status, lines = result['out']
    assert status == 130, '\n'.join(f'[{n}] {l}' for n, l in lines[-60:])
    assert any('run ended (interrupted)' in line for n, line in lines if n == 'plant')
    real = read(tmp_path / 'bag')
    ev = [m for _, m in real['/gait/events']]
    assert ev[-1].name == 'run_end' and ev[-1].message == 'interrupted'
    t_end = int(ev[-1].values[0].value)
    assert real['/clock'][-1][0] == t_end > 0
    # the final energy came with the run_end
    assert real['/energy'][-1][0] == t_end
    from vla_biped.analysis.replay import replay
    from vla_biped.analysis.report import summary_of

    s = summary_of(replay(tmp_path / 'bag', model))
    assert s['simulated_time_s'] == pytest.approx(t_end * 1e-9, abs=1e-12)


def test_listened_pingpong_baseline_delivers_every_message():
    """The bench's baseline of a recorded lockstep (a third process reading both topics):
    it runs, and its listener took every message of both directions (else it raises)."""
    from vla_biped.nodes.dds_bench import pingpong_real_time_factor

    rtf = pingpong_real_time_factor(200, env=dds_env(), listener=True)
    assert np.isfinite(rtf) and rtf > 0
