"""rosbag2/MCAP recording on simulated time; reading back with rosbags and mcap; crashes."""

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from vla_biped.ros import RecorderError
from vla_biped.ros import messages as M
from vla_biped.ros.qos import QosProfile
from vla_biped.ros.recorder import (
    BagRecorder,
    bag_metadata,
    read_bag,
    read_truncated_mcap,
    recover_bag,
)
from vla_biped.ros.runtime import EmbeddedContext, NodeBase

ROOT = Path(__file__).resolve().parent.parent

TOPICS = {
    '/joint_states': ('sensor_msgs/msg/JointState', 10),
    '/pose': ('geometry_msgs/msg/PoseStamped', QosProfile(depth=5, reliability='best_effort')),
    '/tf': ('tf2_msgs/msg/TFMessage', 100),
    '/clock': ('rosgraph_msgs/msg/Clock', QosProfile(depth=1, reliability='best_effort')),
    '/torque': ('std_msgs/msg/Float64MultiArray', 10),
    '/status': ('std_msgs/msg/String', QosProfile(depth=1, durability='transient_local')),
    '/unused': ('std_msgs/msg/String', 10),
}


def sample(topic, i):
    t = 1_000_000 * i + 7
    stamp = M.time_msg(t)
    if topic == '/joint_states':
        return M.make('sensor_msgs/msg/JointState', header={'stamp': stamp, 'frame_id': 'base'},
                      name=['hip', 'knee', 'ankle'], position=[0.1 * i, -0.2, 0.3],
                      velocity=[1.0, 2.0, 3.0], effort=[i, 0, -i])
    if topic == '/pose':
        return M.make('geometry_msgs/msg/PoseStamped', header={'stamp': stamp, 'frame_id': 'w'},
                      pose={'position': {'x': i, 'y': 2.0, 'z': 0.8},
                            'orientation': {'w': 1.0}})
    if topic == '/tf':
        return M.make('tf2_msgs/msg/TFMessage', transforms=[
            {'header': {'stamp': stamp, 'frame_id': 'world'}, 'child_frame_id': 'pelvis',
             'transform': {'translation': {'x': 0.01 * i}, 'rotation': {'w': 1.0}}},
            {'header': {'stamp': stamp, 'frame_id': 'pelvis'}, 'child_frame_id': 'head',
             'transform': {'translation': {'z': 0.5}, 'rotation': {'x': 0.1, 'w': 0.99}}}])
    if topic == '/clock':
        return M.make('rosgraph_msgs/msg/Clock', clock=stamp)
    if topic == '/torque':
        return M.make('std_msgs/msg/Float64MultiArray',
                      layout={'dim': [{'label': 'joint', 'size': 4, 'stride': 4}]},
                      data=np.arange(4.0) * i)
    return M.make('std_msgs/msg/String', data=f'status {i} ✓')


def write_sample_bag(path, n=5, **kwargs):
    written = []
    with BagRecorder(path, TOPICS, **kwargs) as rec:
        for i in range(n):
            for topic in TOPICS:
                if topic == '/unused':
                    continue
                msg = sample(topic, i)
                t = 1_000_000 * i + 7
                rec.write(topic, msg, t)
                written.append((topic, TOPICS[topic][0], t, msg))
    assert rec.closed
    return written


def cdr(type_name, msg):
    return bytes(M.typestore().serialize_cdr(msg, type_name))


def assert_same(a, b):
    """Field-by-field equality of two typestore messages (numpy arrays included)."""
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        if name == '__msgtype__':
            continue
        x, y = getattr(a, name), getattr(b, name)
        if hasattr(x, '__dataclass_fields__'):
            assert_same(x, y)
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        elif isinstance(x, list):
            assert len(x) == len(y)
            for u, v in zip(x, y):
                if hasattr(u, '__dataclass_fields__'):
                    assert_same(u, v)
                else:
                    assert u == v
        else:
            assert x == y


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_roundtrip_with_rosbags_and_mcap_readers(tmp_path, compression):
    bag = tmp_path / 'run'
    written = write_sample_bag(bag, n=5, chunk_size=512, compression=compression)
    expected = [(topic, t, cdr(typ, msg)) for topic, typ, t, msg in written]
    # 1. rosbags' rosbag2 Reader (through metadata.yaml)
    with Reader(bag) as reader:
        raw = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(raw) == sorted(expected)
    # 2. read_bag decodes; message order is log-time order, payloads equal the originals
    back = list(read_bag(bag))
    assert [(m.topic, m.log_time_ns) for m in back] == [(tp, t) for tp, _, t, _ in written]
    for m, (topic, typ, t, msg) in zip(back, written):
        assert m.type == typ
        assert_same(m.msg, msg)
    # 3. the mcap library's seeking reader on the finished file
    mcap_file = bag / 'run_0.mcap'
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        got = [(ch.topic, msg.log_time, bytes(msg.data))
               for _, ch, msg in reader.iter_messages(log_time_order=False)]
        summary = reader.get_summary()
        header = reader.get_header()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert got == expected
    assert header.profile == 'ros2'
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        typ: 'ros2msg' for typ, _ in TOPICS.values()}
    chans = {c.topic: c for c in summary.channels.values()}
    assert set(chans) == set(TOPICS)
    assert all(c.message_encoding == 'cdr' for c in chans.values())
    assert chans['/tf'].metadata['topic_type_hash'].startswith('RIHS01_')
    qos = yaml.safe_load(chans['/pose'].metadata['offered_qos_profiles'])
    assert qos[0]['reliability'] == 'best_effort' and qos[0]['depth'] == 5
    assert summary.statistics.message_count == len(written)
    assert summary.statistics.chunk_count > 1
    served = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
    assert served['message_count'] == len(written)
    # 4. the truncation-tolerant reader agrees on a finished file
    tr = read_truncated_mcap(bag)
    assert tr.footer and not tr.truncated and tr.error is None
    assert tr.complete_bytes == tr.file_bytes
    assert [(m.topic, m.log_time_ns) for m in tr.messages] == [(tp, t) for tp, _, t, _ in written]


def test_metadata_yaml_topics_counts_and_qos(tmp_path):
    bag = tmp_path / 'meta'
    written = write_sample_bag(bag, n=4)
    info = bag_metadata(bag)
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['meta_0.mcap']
    assert info['message_count'] == len(written) == 24
    assert info['starting_time']['nanoseconds_since_epoch'] == 7  # simulated, not wall time
    assert info['duration']['nanoseconds'] == 3_000_000
    assert info['custom_data'] == {'vla_biped.log_time': 'simulated_ns'}
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == set(TOPICS)
    for name, (typ, _) in TOPICS.items():
        md = topics[name]['topic_metadata']
        assert md['type'] == typ and md['serialization_format'] == 'cdr'
        assert md['type_description_hash'] == M.typestore().hash_rihs01(typ)
        assert topics[name]['message_count'] == (0 if name == '/unused' else 4)
    q = topics['/status']['topic_metadata']['offered_qos_profiles']
    assert q == [{
        'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
        'durability': 'transient_local', 'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}]
    assert topics['/tf']['topic_metadata']['offered_qos_profiles'][0]['depth'] == 100


def test_metadata_version_8(tmp_path):
    bag = tmp_path / 'v8'
    with BagRecorder(bag, {'/s': ('std_msgs/msg/String', 3)}, version=8) as rec:
        rec.write('/s', M.make('std_msgs/msg/String', data='x'), 5)
    info = bag_metadata(bag)
    assert info['version'] == 8
    q = info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert isinstance(q, str) and yaml.safe_load(q)[0]['history'] == 1
    assert [m.msg.data for m in read_bag(bag)] == ['x']


def test_recording_a_context_uses_sim_time(tmp_path):
    ctx = EmbeddedContext()
    sim = NodeBase('sim', context=ctx)
    js = sim.create_publisher('sensor_msgs/msg/JointState', 'joint_states', 10)
    ctl = NodeBase('controller', context=ctx)
    torque = ctl.create_publisher('std_msgs/msg/Float64MultiArray', 'torque', 10)
    ctl.create_subscription('sensor_msgs/msg/JointState', '/joint_states',
                            lambda m: torque.publish(ctl.make('std_msgs/msg/Float64MultiArray',
                                                              data=m.position * 2)))
    bag = tmp_path / 'ctx'
    rec = BagRecorder.for_context(bag, ctx)
    assert set(rec.topics) == {'/clock', '/joint_states', '/torque'}
    assert rec.topics['/clock'][1].reliability == 'best_effort'  # the clock's QoS
    for k in range(1, 4):
        ctx.publish_clock(k * 500_000)
        js.publish(sim.make('sensor_msgs/msg/JointState', name=['a'], position=[float(k)]))
        ctx.spin_until_idle()
    rec.close()
    ctx.publish_clock(9_000_000)  # after close: detached, not recorded
    got = [(m.topic, m.log_time_ns) for m in read_bag(bag)]
    assert got == [(t, k * 500_000) for k in range(1, 4)
                   for t in ('/clock', '/joint_states', '/torque')]
    assert [m.msg.data[0] for m in read_bag(bag, topics=['/torque'])] == [2.0, 4.0, 6.0]


def test_recorder_errors(tmp_path):
    bag = tmp_path / 'e'
    rec = BagRecorder(bag, {'/s': 'std_msgs/msg/String'})
    with pytest.raises(RecorderError, match='not recorded'):
        rec.write('/x', M.make('std_msgs/msg/String'), 0)
    with pytest.raises(RecorderError, match='records std_msgs/msg/String'):
        rec.write('/s', M.make('std_msgs/msg/Float64'), 0)
    with pytest.raises(RecorderError, match='log time'):
        rec.write('/s', M.make('std_msgs/msg/String'), -1)
    with pytest.raises(RecorderError, match='log time'):
        rec.write('/s', M.make('std_msgs/msg/String'), 1.5)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecorderError, match='closed'):
        rec.write('/s', M.make('std_msgs/msg/String'), 0)
    with pytest.raises(RecorderError, match='exists already'):
        BagRecorder(bag, {'/s': 'std_msgs/msg/String'})
    with pytest.raises(RecorderError, match='compression'):
        BagRecorder(tmp_path / 'c', {'/s': 'std_msgs/msg/String'}, compression='gzip')
    with pytest.raises(RecorderError, match='at least one topic'):
        BagRecorder(tmp_path / 'd', {})
    ctx = EmbeddedContext()
    NodeBase('n', context=ctx).create_publisher('std_msgs/msg/Float64', '/s', 1)
    rec2 = BagRecorder(tmp_path / 'f', {'/s': 'std_msgs/msg/String'})
    with pytest.raises(RecorderError, match='std_msgs/msg/Float64 in the context'):
        rec2.attach(ctx)
    rec2.close()


def test_signal_during_write_is_deferred(tmp_path):
    seen = []
    old = signal.signal(signal.SIGUSR1, lambda s, f: seen.append(s))
    try:
        bag = tmp_path / 'sig'
        rec = BagRecorder(bag, {'/s': 'std_msgs/msg/String'})
        rec.install_signal_handlers(signals=(signal.SIGUSR1,))
        assert signal.getsignal(signal.SIGUSR1) == rec._on_signal
        rec._in_write = True          # as if the signal came inside write()
        rec._on_signal(signal.SIGUSR1, None)
        rec._in_write = False
        assert not rec.closed and seen == []
        rec.write('/s', M.make('std_msgs/msg/String', data='last'), 3)
        assert rec.closed and seen == [signal.SIGUSR1]  # closed, then the old handler ran
        assert signal.getsignal(signal.SIGUSR1) is not rec._on_signal
        assert [m.msg.data for m in read_bag(bag)] == ['last']
    finally:
        signal.signal(signal.SIGUSR1, old)


# ------------------------------------------------------------------ subprocess writers

CHILD = textwrap.dedent("""
    import signal, sys, time
    import numpy as np
    sys.path.insert(0, {root!r})
    from vla_biped.ros import messages as M
    from vla_biped.ros.recorder import BagRecorder
    bag, n, chunk, interval, handlers = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), \\
        int(sys.argv[4]), sys.argv[5] == '1'
    rec = BagRecorder(bag, {{'/joint_states': ('sensor_msgs/msg/JointState', 10)}},
                      chunk_size=chunk, flush_interval_ns=interval or None, compression='zstd')
    if handlers:
        # a child started with SIGINT ignored (background job) would keep ignoring it
        signal.signal(signal.SIGINT, signal.default_int_handler)
        rec.install_signal_handlers()
    names = ['joint_%02d' % k for k in range(17)]
    try:
        for i in range(n):
            rec.write('/joint_states', M.make('sensor_msgs/msg/JointState',
                      header={{'stamp': M.time_msg(i * 1_000_000)}}, name=names,
                      position=np.full(17, float(i)), velocity=np.arange(17.0),
                      effort=np.zeros(17)), i * 1_000_000)
            print(i + 1, flush=True)
        time.sleep(120)   # wait here to be killed
    except KeyboardInterrupt:
        print('interrupted', flush=True)
        sys.exit(3)
""")


def run_child(tmp_path, n, chunk=1 << 20, interval=0, handlers=False):
    script = tmp_path / 'child.py'
    script.write_text(CHILD.format(root=str(ROOT)))
    bag = tmp_path / 'crash'
    proc = subprocess.Popen([sys.executable, str(script), str(bag), str(n), str(chunk),
                             str(interval), '1' if handlers else '0'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    last = 0
    for line in proc.stdout:
        last = int(line)
        if last == n:
            break
    assert last == n, proc.stderr.read()
    return proc, bag


def check_prefix(messages, n):
    positions = [int(m.msg.position[0]) for m in messages]
    assert positions == list(range(len(positions)))  # in order, nothing missing or garbled
    assert all(m.log_time_ns == i * 1_000_000 for i, m in enumerate(messages))
    assert all(m.topic == '/joint_states' for m in messages)
    assert len(positions) <= n


def test_sigkill_keeps_completed_chunks(tmp_path):
    n = 60
    proc, bag = run_child(tmp_path, n, chunk=4096)
    proc.kill()  # SIGKILL
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (bag / 'metadata.yaml').exists()
    tr = read_truncated_mcap(bag)
    assert tr.truncated and not tr.footer and tr.error is None
    assert tr.chunks >= 5
    check_prefix(tr.messages, n)
    per_chunk = n // tr.chunks + 1
    assert n - 2 * per_chunk <= len(tr.messages) < n  # only the chunk in progress is lost
    # an unfinished bag is not a rosbag2 bag for rosbags: it has no metadata.yaml
    with pytest.raises(FileNotFoundError, match='Expected metadata file'):
        list(read_bag(bag))
    assert tr.topics['/joint_states'][0] == 'sensor_msgs/msg/JointState'
    # recover_bag turns what survived into a finished bag
    fixed = tmp_path / 'fixed'
    recover_bag(bag, fixed)
    again = list(read_bag(fixed))
    assert [m.log_time_ns for m in again] == [m.log_time_ns for m in tr.messages]
    info = bag_metadata(fixed)
    assert info['message_count'] == len(tr.messages)
    assert info['custom_data']['vla_biped.recovered_from'] == str(bag)
    qos = info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'][0]
    assert (qos['depth'], qos['reliability']) == (10, 'reliable')


def test_sigkill_with_sim_time_flush_interval(tmp_path):
    """Chunks also end every 10 ms of simulated time: the loss is bounded in sim time."""
    proc, bag = run_child(tmp_path, 57, chunk=1 << 24, interval=10_000_000)
    proc.kill()
    proc.wait(timeout=30)
    tr = read_truncated_mcap(bag / 'crash_0.mcap')
    check_prefix(tr.messages, 57)
    # flushes after the messages at t = 10, 20, 30, 40, 50 ms: messages 0..50 are safe
    assert len(tr.messages) == 51 and tr.chunks == 5


def test_truncated_reader_on_cut_files(tmp_path):
    """Cutting a finished file at every kind of place yields a clean prefix, never garbage."""
    bag = tmp_path / 'cut'
    write_sample_bag(bag, n=6, chunk_size=300)
    data = (bag / 'cut_0.mcap').read_bytes()
    full = read_truncated_mcap(bag)
    counts = []
    for cut in range(0, len(data), max(1, len(data) // 97)):
        f = tmp_path / f'cut_{cut}.mcap'
        f.write_bytes(data[:max(cut, 8)])
        tr = read_truncated_mcap(f)
        assert tr.error is None and tr.truncated
        assert [(m.topic, m.log_time_ns) for m in tr.messages] == \
            [(m.topic, m.log_time_ns) for m in full.messages[:len(tr.messages)]]
        counts.append(len(tr.messages))
    assert counts == sorted(counts) and counts[-1] > 0
    f = tmp_path / 'notmcap.mcap'
    f.write_bytes(b'hello world')
    with pytest.raises(RecorderError, match='not an MCAP'):
        read_truncated_mcap(f)


@pytest.mark.parametrize('sig, rc', [(signal.SIGTERM, -signal.SIGTERM), (signal.SIGINT, 3)])
def test_sigterm_sigint_close_the_bag(tmp_path, sig, rc):
    proc, bag = run_child(tmp_path, 25, chunk=4096, handlers=True)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == rc, err
    if sig == signal.SIGINT:
        assert 'interrupted' in out
    msgs = list(read_bag(bag))  # finished: rosbags opens it through metadata.yaml
    check_prefix(msgs, 25)
    assert len(msgs) == 25
    assert bag_metadata(bag)['message_count'] == 25
    with open(bag / 'crash_0.mcap', 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 25


def test_fast_tap_and_raw_writes_record_typestore_bytes(tmp_path):
    """The recorder node's path (make_tap with the fast serializers) and writes of raw CDR
    (bytes, bytearray, memoryview) store exactly the typestore's bytes; counts, times and
    the flush interval as with ``write``."""
    from vla_biped.nodes.wire import SERIALIZERS, Wire

    ctx = EmbeddedContext()
    node = NodeBase('sim', context=ctx)
    js = node.create_publisher('sensor_msgs/msg/JointState', '/joint_states', 10)
    cmd = node.create_publisher('std_msgs/msg/Float64MultiArray', '/cmd', 10)
    bag = tmp_path / 'tap'
    rec = BagRecorder(bag, {'/clock': ('rosgraph_msgs/msg/Clock', 1),
                            '/joint_states': ('sensor_msgs/msg/JointState', 10),
                            '/cmd': ('std_msgs/msg/Float64MultiArray', 10),
                            '/raw': ('std_msgs/msg/String', 10)},
                      chunk_size=700, flush_interval_ns=3_000_000)
    handle = ctx.add_tap(rec.make_tap(SERIALIZERS), topics=list(rec.topics))
    w = Wire()
    expected = []
    for k in range(40):
        t = 1_000_000 * k + 3
        ctx.publish_clock(t)
        a = w.joint_state(t, 'w' * (k % 5), ('a', 'bb', 'ccc')[:k % 4], np.arange(k % 4) * 0.5,
                          np.ones(k % 4), () if k % 2 else np.zeros(k % 4))
        b = w.float64_array(np.arange(k % 3, dtype=float), [('j', k % 3, k % 3)])
        js.publish(a)
        cmd.publish(b)
        raw = cdr('std_msgs/msg/String', M.make('std_msgs/msg/String', data='x' * (k % 7)))
        rec.write('/raw', (bytes, bytearray, memoryview)[k % 3](raw), t)
        expected += [('/clock', t, cdr('rosgraph_msgs/msg/Clock', M.make(
                         'rosgraph_msgs/msg/Clock', clock=M.time_msg(t)))),
                     ('/joint_states', t, cdr('sensor_msgs/msg/JointState', a)),
                     ('/cmd', t, cdr('std_msgs/msg/Float64MultiArray', b)),
                     ('/raw', t, raw)]
    ctx.remove_tap(handle)
    assert rec.message_counts == {'/clock': 40, '/joint_states': 40, '/cmd': 40, '/raw': 40}
    rec.close()
    with Reader(bag) as reader:
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert got == expected
    info = bag_metadata(bag)
    assert info['message_count'] == 160
    assert info['starting_time']['nanoseconds_since_epoch'] == 3
    assert info['duration']['nanoseconds'] == 39_000_000
    with open(bag / 'tap_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 160
    assert summary.statistics.chunk_count >= 14   # by the 3 ms interval, and by size


def test_empty_bag_metadata(tmp_path):
    bag = tmp_path / 'empty'
    with BagRecorder(bag, {'/s': 'std_msgs/msg/String'}):
        pass
    info = bag_metadata(bag)
    assert info['message_count'] == 0
    assert list(read_bag(bag)) == []
