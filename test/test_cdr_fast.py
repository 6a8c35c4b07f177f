"""The recorder's fast paths against the libraries they stand in for, byte for byte:

* the hand-written CDR of :data:`vla_biped.nodes.wire.SERIALIZERS` against the rosbags
  typestore's ``serialize_cdr``, on many random messages (built by :class:`Wire` and by
  ``messages.make``): empty and odd-length arrays, strings of every length mod 4 (and
  multi-byte UTF-8), every alignment, repeated layouts;
* :class:`vla_biped.ros.mcap_fast.McapWriter` against ``mcap.writer.Writer`` on random call
  sequences (schemas, channels, messages, flushes, metadata; every compression; chunk sizes
  from 1 byte to 1 MiB).
"""

import io
import random

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from vla_biped.nodes.wire import SERIALIZERS, Wire
from vla_biped.ros import messages as M
from vla_biped.ros.mcap_fast import McapWriter

ALPHABET = 'abcXYZ_/0é✓'


def _text(rng, k=None):
    k = rng.randint(0, 9) if k is None else k
    return ''.join(rng.choice(ALPHABET) for _ in range(k))


def _vec(rng, n):
    return np.array([rng.uniform(-1e3, 1e3) for _ in range(n)])


def _messages(seed, count):
    """(type name, message) pairs, random, by Wire and by make."""
    rng = random.Random(seed)
    w = Wire()
    stamps = [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, 2**31 * 10**9 - 1]
    names_pool = [tuple(_text(rng, k % 7) for k in range(n)) for n in range(0, 8)]
    dims_pool = [[(_text(rng, k), rng.randint(0, 9), rng.randint(0, 99)) for k in range(nd)]
                 for nd in range(4)]
    out = []
    for _ in range(count):
        ns = rng.choice(stamps + [rng.randrange(0, 2**31 * 10**9)])
        fr = _text(rng)
        kind = rng.randrange(9)
        if kind == 0:
            names = rng.choice(names_pool)
            n = len(names)
            sizes = [rng.choice([n, 0, rng.randint(0, 9)]) for _ in range(3)]
            if rng.random() < 0.5:
                msg = w.joint_state(ns, fr, names, _vec(rng, sizes[0]), _vec(rng, sizes[1]),
                                    _vec(rng, sizes[2]))
            else:
                msg = M.make('sensor_msgs/msg/JointState',
                             header={'stamp': M.time_msg(ns), 'frame_id': fr},
                             name=list(names), position=_vec(rng, sizes[0]).tolist(),
                             velocity=_vec(rng, sizes[1]), effort=_vec(rng, sizes[2]))
            out.append(('sensor_msgs/msg/JointState', msg))
        elif kind == 1:
            out.append(('geometry_msgs/msg/PoseStamped',
                        w.pose_stamped(ns, fr, _vec(rng, 3), _vec(rng, 4))))
        elif kind == 2:
            cov = None if rng.random() < 0.3 else _vec(rng, 36)
            out.append(('geometry_msgs/msg/PoseWithCovarianceStamped',
                        w.pose_cov_stamped(ns, fr, _vec(rng, 3), _vec(rng, 4), cov)))
        elif kind == 3:
            out.append(('geometry_msgs/msg/WrenchStamped',
                        w.wrench_stamped(ns, fr, _vec(rng, 3), _vec(rng, 3))))
        elif kind == 4:
            out.append(('geometry_msgs/msg/PointStamped', w.point_stamped(ns, fr, _vec(rng, 3))))
        elif kind == 5:
            out.append(('rosgraph_msgs/msg/Clock', w.clock(ns)))
        elif kind == 6:
            out.append(('std_msgs/msg/String', w.string(_text(rng, rng.randint(0, 17)))))
        elif kind == 7:
            dims = rng.choice(dims_pool)
            data = _vec(rng, rng.randint(0, 13))
            if rng.random() < 0.6:
                msg = w.float64_array(data, dims)
            else:
                msg = M.make('std_msgs/msg/Float64MultiArray', layout={
                    'dim': [{'label': a, 'size': b, 'stride': c} for a, b, c in dims],
                    'data_offset': rng.randint(0, 5)}, data=data)
            out.append(('std_msgs/msg/Float64MultiArray', msg))
        else:
            tfs = [(rng.choice(stamps), _text(rng), _text(rng), _vec(rng, 3), _vec(rng, 4))
                   for _ in range(rng.randint(0, 4))]
            out.append(('tf2_msgs/msg/TFMessage', w.tf(tfs)))
    return out


@pytest.mark.parametrize('seed', range(4))
def test_fast_cdr_equals_serialize_cdr_on_random_messages(seed):
    ts = M.typestore()
    msgs = _messages(seed, 1500)
    assert {tn for tn, _ in msgs} == set(SERIALIZERS)
    for tn, msg in msgs:
        fast = SERIALIZERS[tn](msg)
        assert isinstance(fast, bytes)
        assert fast == bytes(ts.serialize_cdr(msg, tn)), (tn, msg)


def test_fast_cdr_of_strided_arrays_and_shared_objects():
    """A strided float64 view (which the typestore refuses) gives the bytes of its values;
    Wire's shared headers, times and layouts give the bytes of fresh ones."""
    ts = M.typestore()
    t = ts.types
    hdr = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=3, nanosec=5),
                                   frame_id='odd')
    tn = 'sensor_msgs/msg/JointState'

    def js(position):
        return t[tn](header=hdr, name=['a', 'bc'], position=position,
                     velocity=np.arange(2, dtype=np.float64), effort=np.zeros(0))

    view = np.array([1.5, 9.0, 2.5])[::2]
    assert SERIALIZERS[tn](js(view)) == bytes(ts.serialize_cdr(js(view.copy()), tn))
    w = Wire()
    a = w.float64_array([1.0, 2.0], [('x', 2, 2)])
    b = w.float64_array([3.0], [('x', 2, 2)])
    assert a.layout is b.layout   # shared: encoded once
    fresh = M.make('std_msgs/msg/Float64MultiArray',
                   layout={'dim': [{'label': 'x', 'size': 2, 'stride': 2}]}, data=[3.0])
    tm = 'std_msgs/msg/Float64MultiArray'
    assert SERIALIZERS[tm](b) == SERIALIZERS[tm](fresh) == bytes(ts.serialize_cdr(fresh, tm))
    assert SERIALIZERS[tm](a) == bytes(ts.serialize_cdr(a, tm))
    assert w.clock(7).clock is w.header(7, 'f').stamp
    assert w.header(7, 'f') is w.header(7, 'f') and w.time(8) is not w.time(7)


_CT = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}


def _mcap_pair(rng, compression, chunk_size):
    a, b = io.BytesIO(), io.BytesIO()
    ref = Writer(a, chunk_size=chunk_size, compression=_CT[compression], enable_crcs=True)
    fast = McapWriter(b, chunk_size=chunk_size, compression=compression)
    ops = [('start', 'ros2', 'lib x')]
    n_schemas = rng.randint(1, 4)
    for i in range(n_schemas):
        ops.append(('schema', f'pkg/msg/T{i}', 'ros2msg', rng.randbytes(rng.randint(0, 300))))
    n_channels = rng.randint(1, 6)
    for i in range(n_channels):
        ops.append(('channel', f'/t{i}', 'cdr', rng.randint(1, n_schemas),
                    {'offered_qos_profiles': 'x' * i, 'topic_type_hash': 'RIHS01_'}))
    t = rng.randint(0, 10**9)
    for k in range(rng.randint(0, 300)):
        r = rng.random()
        if r < 0.02:
            ops.append(('flush',))
        elif r < 0.03:
            ops.append(('metadata', f'md{k}', {'k': str(k)}))
        else:
            t = max(0, t + rng.choice([0, 1, 200_000, -300_000]))
            ops.append(('message', rng.randint(1, n_channels), t,
                        rng.randbytes(rng.randint(0, 200)), rng.randint(0, 2**32 - 1)))
    ops += [('flush',), ('metadata', 'rosbag2', {'serialized_metadata': 'yaml'}), ('finish',)]
    for op, *args in ops:
        for wr in (ref, fast):
            if op == 'start':
                wr.start(profile=args[0], library=args[1])
            elif op == 'schema':
                wr.register_schema(name=args[0], encoding=args[1], data=args[2])
            elif op == 'channel':
                wr.register_channel(topic=args[0], message_encoding=args[1],
                                    schema_id=args[2], metadata=args[3])
            elif op == 'message':
                wr.add_message(channel_id=args[0], log_time=args[1], data=args[2],
                               publish_time=args[1], sequence=args[3])
            elif op == 'flush':
                wr.flush()
            elif op == 'metadata':
                wr.add_metadata(args[0], args[1])
            else:
                wr.finish()
    return a.getvalue(), b.getvalue()


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_mcap_writer_is_byte_identical_to_the_mcap_library(compression):
    rng = random.Random(compression)
    for _ in range(40):
        chunk_size = rng.choice([1, 64, 512, 4096, 1 << 20])
        ref, fast = _mcap_pair(rng, compression, chunk_size)
        assert fast == ref
    reader = make_reader(io.BytesIO(fast))
    assert reader.get_summary().statistics.message_count == \
        sum(1 for _ in reader.iter_messages())


def test_rclpy_cdr_in_and_out_of_the_lockstep():
    """The per-period messages the nodes publish and take as CDR on rclpy
    (``wire.joint_state_cdr``, ``float64_array_cdr``, ``JointStateDecoder``,
    ``Float64ArrayDecoder``): rclpy deserializes what they write, they decode what rclpy
    writes (its padding is uninitialized: not compared), for changing layouts."""
    from vla_biped.ros.runtime import rclpy_importable
    if not rclpy_importable():
        pytest.skip('rclpy is not installed')
    import numpy as np
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from vla_biped.nodes import topics as T
    from vla_biped.nodes.wire import (CdrError, Float64ArrayDecoder, JointStateDecoder,
                                      float64_array_cdr, joint_state_cdr)

    rng = np.random.default_rng(5)
    dec = JointStateDecoder()
    for frame in ('left_toe', 'right_heel', '', 'left_toe'):
        for n, with_effort in ((21, True), (16, False), (21, False), (21, True)):
            names = T.STATE_JOINT_NAMES[:n]
            p, v = rng.normal(size=n), rng.normal(size=n)
            e = rng.normal(size=n) if with_effort else np.zeros(0)
            t = int(rng.integers(0, 2**40))
            cdr = joint_state_cdr(t, frame, names, p, v, e)
            ref = deserialize_message(cdr, JointState)
            for got in (dec(cdr), dec(serialize_message(ref))):
                assert got.header.frame_id == ref.header.frame_id == frame
                assert list(got.name) == list(ref.name) == list(names)
                assert got.header.stamp.sec * 10**9 + got.header.stamp.nanosec == t
                for a, b, want in ((got.position, ref.position, p), (got.velocity, ref.velocity, v),
                                   (got.effort, ref.effort, e)):
                    assert np.array_equal(a, np.array(b)) and np.array_equal(a, want)
    fdec = Float64ArrayDecoder()
    for dims in ([('joints', 16, 16)], [], [('a', 2, 2), ('bcd', 8, 1)], [('joints', 16, 16)]):
        for n in (16, 0, 3):
            x = rng.normal(size=n)
            cdr = float64_array_cdr(x, dims)
            ref = deserialize_message(cdr, Float64MultiArray)
            assert [(d.label, d.size, d.stride) for d in ref.layout.dim] == [tuple(d) for d in dims]
            assert np.array_equal(fdec(cdr), x) and np.array_equal(fdec(serialize_message(ref)), x)
    # the contact forces: the embedded message's fast serialization, byte for byte, and what
    # rclpy reads
    from geometry_msgs.msg import WrenchStamped

    from vla_biped.nodes.wire import ser_wrench_stamped, wrench_stamped_cdr
    emb = Wire('embedded')
    for frame in ('world', 'left_toe', ''):
        f = rng.normal(size=3) * 300.0
        t = int(rng.integers(0, 2**40))
        cdr = wrench_stamped_cdr(t, frame, f)
        assert cdr == ser_wrench_stamped(emb.wrench_stamped(t, frame, f))
        ref = deserialize_message(cdr, WrenchStamped)
        assert ref.header.frame_id == frame and (ref.wrench.force.x, ref.wrench.force.y,
                                                 ref.wrench.force.z) == tuple(f)
        assert ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec == t
    # the ground truth's head pose, likewise
    from geometry_msgs.msg import PoseStamped

    from vla_biped.nodes.wire import pose_stamped_cdr, ser_pose_stamped
    for frame in ('world', 'left_toe', ''):
        p, q = rng.normal(size=3), rng.normal(size=4)
        t = int(rng.integers(0, 2**40))
        cdr = pose_stamped_cdr(t, frame, p, q)
        assert cdr == ser_pose_stamped(emb.pose_stamped(t, frame, p, q))
        ref = deserialize_message(cdr, PoseStamped)
        o = ref.pose.orientation
        assert ref.header.frame_id == frame and (ref.pose.position.x, ref.pose.position.y,
                                                 ref.pose.position.z) == tuple(p)
        assert (o.x, o.y, o.z, o.w) == tuple(q)
        assert ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec == t
    with pytest.raises(CdrError):
        JointStateDecoder()(joint_state_cdr(0, 'x', ('a',), [1.0], [1.0], [1.0])[:-8])
    with pytest.raises(CdrError):
        Float64ArrayDecoder()(float64_array_cdr([1.0, 2.0], [('j', 2, 2)])[:-8])


def test_lockstep_batches_round_trip_and_decode_as_uint8_multiarray():
    """The batches of the lockstep's messages for the recorder (wire.batch_cdr): entries
    back as they went in, the message a std_msgs/UInt8MultiArray any CDR reader decodes,
    and a cut batch an error."""
    from vla_biped.nodes.wire import CdrError, batch_cdr, batch_entries

    rng = random.Random(7)
    entries = [(rng.randrange(10**12), rng.randrange(2**62), bytes(rng.randrange(256) for _ in range(rng.randrange(40))))
               for _ in range(60)]
    cdr = batch_cdr(entries)
    assert batch_entries(cdr) == entries
    m = M.typestore().deserialize_cdr(cdr, 'std_msgs/msg/UInt8MultiArray')
    assert m.layout.dim == [] and m.layout.data_offset == 0 and len(m.data) == len(cdr) - 16
    assert batch_entries(batch_cdr([])) == []
    with pytest.raises(CdrError):
        batch_entries(cdr[:-1])
    with pytest.raises(CdrError):
        batch_entries(b'\x00\x01\x00\x00' + cdr[4:12])


def test_the_recorder_reads_the_lockstep_topics_from_their_batches_only():
    """The start handshake waits for the recorder on a lockstep topic or on its batch,
    whichever it reads (recorder:lockstep_batches), and on every other topic."""
    from vla_biped.nodes import topics as T
    from vla_biped.nodes.handshake import DEFAULT_WAIT_FOR, expected_readers, pending

    class Info:
        def __init__(self, name):
            self.node_name = name

    class Graph:        # what rclpy's graph API answers: subscriptions by topic
        def __init__(self, subs):
            self.subs = subs

        def get_subscriptions_info_by_topic(self, topic):
            return [Info(n) for n in self.subs.get(topic, ())]

    class Pub:
        def __init__(self, n):
            self.n = n

        def get_subscription_count(self):
            return self.n

    js, bjs = '/joint_states', T.batch_topic('/joint_states')
    assert expected_readers(js, DEFAULT_WAIT_FOR) == ('controller', 'recorder')
    for name in T.BATCHED_TOPICS:
        assert expected_readers(T.batch_topic(name), DEFAULT_WAIT_FOR) == ('recorder',)
    assert set(T.BATCHED_TOPICS) == set(T.LOCKSTEP_TOPICS) | {'/contact/left_foot', '/contact/right_foot'}
    with pytest.raises(KeyError):
        T.batch_topic('/clock')
    writers = lambda graph: {t: Pub(len(graph.subs.get(t, ()))) for t in (js, bjs)}
    # batches (the default): the recorder on the batch only
    g = Graph({js: ['controller'], bjs: ['recorder']})
    assert pending(g, writers(g), DEFAULT_WAIT_FOR) == []
    # lockstep_batches false: on the topic only
    g = Graph({js: ['controller', 'recorder']})
    assert pending(g, writers(g), DEFAULT_WAIT_FOR) == []
    # no recorder yet: waited for on both
    g = Graph({js: ['controller']})
    assert len(pending(g, writers(g), DEFAULT_WAIT_FOR)) == 2
    # without the recorder in wait_for, nothing waits for it
    assert pending(g, writers(g), ('controller', 'vision')) == []
    # a contact topic (no reader but the recorder): the same rule
    ct, bct = '/contact/left_foot', T.batch_topic('/contact/left_foot')
    cw = lambda graph: {t: Pub(len(graph.subs.get(t, ()))) for t in (ct, bct)}
    g = Graph({bct: ['recorder']})
    assert pending(g, cw(g), DEFAULT_WAIT_FOR) == []
    g = Graph({})
    assert len(pending(g, cw(g), DEFAULT_WAIT_FOR)) == 2
