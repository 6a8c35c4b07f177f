"""The node API and its embedded runtime, and the rclpy adapter on real rclpy (where it imports)."""

import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

from vla_biped.ros import MessageError, ParamError, RosRuntimeError, TopicError
from vla_biped.ros import messages as M
from vla_biped.ros import runtime as R
from vla_biped.ros.qos import QosProfile
from vla_biped.ros.runtime import EmbeddedContext, NodeBase, TimeNs, run_node

ROOT = Path(__file__).resolve().parent.parent


class Probe(NodeBase):
    """A node that records what its subscriptions receive into a shared log."""

    def __init__(self, name, log, subs=(), depth=10, **kwargs):
        super().__init__(name, **kwargs)
        self.log = log
        self.pubs = {}
        for topic in subs:
            self.create_subscription('std_msgs/msg/String', topic,
                                     self._cb(topic), depth)

    def _cb(self, topic):
        def cb(msg):
            self.log.append((self.get_name(), topic, msg.data, int(self.get_clock().now())))
        return cb

    def pub(self, topic, depth=10):
        if topic not in self.pubs:
            self.pubs[topic] = self.create_publisher('std_msgs/msg/String', topic, depth)
        return self.pubs[topic]

    def say(self, topic, text):
        self.pub(topic).publish(self.make('std_msgs/msg/String', data=text))


def string(text):
    return M.make('std_msgs/msg/String', data=text)


# ----------------------------------------------------------------------- selection


def test_runtime_follows_the_context():
    ctx = EmbeddedContext()
    assert NodeBase('n', context=ctx).runtime == 'embedded'
    with pytest.raises(RosRuntimeError, match='EmbeddedContext'):
        NodeBase('m', context=ctx, runtime='rclpy')


def test_embedded_runtime_never_imports_rclpy(tmp_path):
    """Even with an importable rclpy on the path, the embedded runtime leaves it alone."""
    fake = tmp_path / 'rclpy'
    fake.mkdir()
    (fake / '__init__.py').write_text("raise RuntimeError('rclpy was imported')\n")
    script = textwrap.dedent("""
        import sys
        from vla_biped.ros import runtime, recorder, params, qos, messages
        from vla_biped.ros.runtime import EmbeddedContext, NodeBase
        from vla_biped.nodes import graph
        assert runtime.rclpy_importable()            # the fake one is findable
        ctx = EmbeddedContext()
        n2 = NodeBase('m', context=ctx)
        n2.create_publisher('std_msgs/msg/String', 'x', 1).publish(
            messages.make('std_msgs/msg/String', data='a'))
        ctx.spin_until_idle()
        assert 'rclpy' not in sys.modules, 'rclpy imported'
        print('ok')
    """)
    env = {'PYTHONPATH': f'{tmp_path}:{ROOT}', 'PATH': '/usr/bin:/bin'}
    out = subprocess.run([sys.executable, '-c', script], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok'


# ---------------------------------------------------------------------- delivery


def build_graph(ctx, log):
    a = Probe('a', log, subs=['/t1', '/t2'], context=ctx)
    b = Probe('b', log, subs=['/t2'], context=ctx)
    c = Probe('c', log, subs=['/t1'], context=ctx)
    return a, b, c


def run_scenario():
    ctx = EmbeddedContext()
    log = []
    a, b, c = build_graph(ctx, log)
    # c re-publishes what it gets on /t1 to /t2 (delivered in the next spin)
    c.create_subscription('std_msgs/msg/String', '/t1',
                          lambda m: c.say('/t2', 'echo-' + m.data), 10)
    b.say('/t1', 'm1')
    a.say('/t2', 'm2')
    c.say('/t1', 'm3')
    first = ctx.spin_once()
    snapshot = list(log)
    second = ctx.spin_once()
    return first, snapshot, second, log, ctx


def test_delivery_order_is_publication_then_node_creation():
    first, snapshot, second, log, ctx = run_scenario()
    # spin 1: only what was queued before it, in publication order; per message the
    # subscriptions in node-creation order (a before c), then creation order inside c
    assert [(n, t, d) for n, t, d, _ in snapshot] == [
        ('a', '/t1', 'm1'), ('c', '/t1', 'm1'),
        ('a', '/t2', 'm2'), ('b', '/t2', 'm2'),
        ('a', '/t1', 'm3'), ('c', '/t1', 'm3'),
    ]
    assert first == 8  # 6 probes + c's two echo callbacks
    # spin 2: the echoes published during spin 1
    assert [(n, t, d) for n, t, d, _ in log[len(snapshot):]] == [
        ('a', '/t2', 'echo-m1'), ('b', '/t2', 'echo-m1'),
        ('a', '/t2', 'echo-m3'), ('b', '/t2', 'echo-m3'),
    ]
    assert second == 4
    assert ctx.pending() == 0 and ctx.spin_once() == 0


def test_delivery_is_deterministic():
    runs = [run_scenario()[3] for _ in range(3)]
    assert runs[0] == runs[1] == runs[2]


def test_subscription_created_later_in_earlier_node_keeps_node_order():
    ctx = EmbeddedContext()
    log = []
    a = Probe('a', log, context=ctx)
    b = Probe('b', log, subs=['/x'], context=ctx)
    a.create_subscription('std_msgs/msg/String', '/x', lambda m: log.append(('a-late', m.data)))
    b.say('/x', 'hello')
    ctx.spin_once()
    assert [e[0] for e in log] == ['a-late', 'b']


def test_qos_depth_drops_oldest():
    ctx = EmbeddedContext()
    log = []
    Probe('shallow', log, subs=['/q'], depth=3, context=ctx)
    Probe('deep', log, subs=['/q'], depth=10, context=ctx)
    keep_all = NodeBase('keep_all', context=ctx)
    everything = []
    keep_all.create_subscription('std_msgs/msg/String', '/q', lambda m: everything.append(m.data),
                                 QosProfile(depth=0, history='keep_all'))
    talker = Probe('talker', log, context=ctx)
    for i in range(14):
        talker.say('/q', str(i))
    ctx.spin_until_idle()
    got = {name: [d for n, _, d, _ in log if n == name] for name in ('shallow', 'deep')}
    assert got['shallow'] == ['11', '12', '13']
    assert got['deep'] == [str(i) for i in range(4, 14)]
    assert everything == [str(i) for i in range(14)]
    subs = {s._node.name: s for s in ctx.subscriptions('/q')}
    assert subs['shallow'].dropped == 11 and subs['deep'].dropped == 4
    assert subs['keep_all'].dropped == 0
    assert subs['shallow'].qos_depth == 3


def test_qos_rejects_bad_depth():
    ctx = EmbeddedContext()
    n = NodeBase('n', context=ctx)
    with pytest.raises(RosRuntimeError, match='depth'):
        n.create_publisher('std_msgs/msg/String', 'x', 0)
    with pytest.raises(RosRuntimeError, match='QoS'):
        n.create_publisher('std_msgs/msg/String', 'x', 'ten')


def test_spin_until_and_deadlock():
    ctx = EmbeddedContext()
    log = []
    ping = Probe('ping', log, context=ctx)
    pong = Probe('pong', log, context=ctx)
    count = {'n': 0}

    def on_ping(msg):
        count['n'] += 1
        pong.say('/pong', msg.data)

    def on_pong(msg):
        if int(msg.data) < 5:
            ping.say('/ping', str(int(msg.data) + 1))

    pong.create_subscription('std_msgs/msg/String', '/ping', on_ping, 1)
    ping.create_subscription('std_msgs/msg/String', '/pong', on_pong, 1)
    ping.say('/ping', '0')
    spins = ctx.spin_until(lambda: count['n'] == 3)
    assert spins == 5 and count['n'] == 3
    with pytest.raises(RosRuntimeError, match='no message left'):
        ctx.spin_until(lambda: count['n'] == 100)
    assert count['n'] == 6
    ping.say('/ping', '0')
    with pytest.raises(RosRuntimeError, match='after 2 spins'):
        ctx.spin_until(lambda: False, max_spins=2)


# ------------------------------------------------------------------------- graph


def test_topic_list_types_and_node_names():
    ctx = EmbeddedContext()
    assert ctx.topic_list() == {}
    sim = NodeBase('sim', context=ctx, namespace='biped')
    sim.create_publisher('sensor_msgs/msg/JointState', 'joint_states', 10)
    sim.create_publisher('tf2_msgs/msg/TFMessage', '/tf', 10)
    ctl = NodeBase('controller', context=ctx)
    ctl.create_subscription('sensor_msgs/msg/JointState', '/biped/joint_states', lambda m: None)
    ctl.create_publisher('std_msgs/Float64MultiArray', '~/torque', 1)  # short type name
    assert ctx.topic_list() == {
        '/biped/joint_states': 'sensor_msgs/msg/JointState',
        '/clock': 'rosgraph_msgs/msg/Clock',
        '/controller/torque': 'std_msgs/msg/Float64MultiArray',
        '/tf': 'tf2_msgs/msg/TFMessage',
    }
    full = ctx.topic_list(include_builtin=True)
    assert full['/rosout'] == 'rcl_interfaces/msg/Log'
    assert full['/parameter_events'] == 'rcl_interfaces/msg/ParameterEvent'
    assert ctx.node_names() == ['/biped/sim', '/controller']
    assert sim.get_fully_qualified_name() == '/biped/sim'
    with pytest.raises(TopicError, match='sensor_msgs/msg/JointState'):
        ctl.create_publisher('std_msgs/msg/String', '/biped/joint_states', 1)
    with pytest.raises(RosRuntimeError, match='already exists'):
        NodeBase('controller', context=ctx)
    sim.destroy_node()
    sim.destroy_node()  # idempotent
    assert ctx.node_names() == ['/controller']
    assert '/tf' not in ctx.topic_list()
    assert '/biped/joint_states' in ctx.topic_list()  # the controller still subscribes
    ctl.destroy_node()
    assert ctx.topic_list() == {}


def test_topic_names_and_remaps():
    assert R.expand_topic_name('x', 'n', '/') == '/x'
    assert R.expand_topic_name('x/y', 'n', '/ns') == '/ns/x/y'
    assert R.expand_topic_name('~/x', 'n', '/ns') == '/ns/n/x'
    assert R.expand_topic_name('/abs', 'n', '/ns') == '/abs'
    for bad in ['', '/a//b', '/1a', 'a b', '/a/', '{node}/x']:
        with pytest.raises(TopicError):
            R.expand_topic_name(bad, 'n', '/')
    with pytest.raises(RosRuntimeError, match='node name'):
        NodeBase('bad-name', context=EmbeddedContext())
    ctx = EmbeddedContext(['--ros-args', '-r', 'state:=/biped/state', '-r', 'ctl:__ns:=/robot'])
    n = NodeBase('ctl', context=ctx)
    assert n.get_fully_qualified_name() == '/robot/ctl'
    assert n.resolve_topic_name('state') == '/biped/state'
    assert n.resolve_topic_name('other') == '/robot/other'


def test_publish_checks_the_message_type():
    ctx = EmbeddedContext()
    n = NodeBase('n', context=ctx)
    pub = n.create_publisher('std_msgs/msg/String', 's', 1)
    with pytest.raises(TopicError, match='std_msgs/msg/Float64'):
        pub.publish(M.make('std_msgs/msg/Float64', data=1.0))
    with pytest.raises(MessageError, match='unknown message type'):
        n.create_publisher('nope_msgs/msg/Nothing', 'z', 1)
    n.destroy_node()
    with pytest.raises(RosRuntimeError, match='destroyed'):
        pub.publish(string('late'))


# ------------------------------------------------------------------------- clock


def test_sim_time_clock_follows_clock_topic():
    ctx = EmbeddedContext()
    log = []
    a = Probe('a', log, subs=['/s'], context=ctx)
    clock_node = NodeBase('sim', context=ctx)
    clock_pub = clock_node.create_publisher('rosgraph_msgs/msg/Clock', '/clock', 1)
    assert a.get_clock().now() == 0  # no /clock yet: ROS time 0, as rclpy with use_sim_time
    assert a.get_parameter('use_sim_time').value is True
    ctx.publish_clock(1_500_000_000)
    now = a.get_clock().now()
    assert isinstance(now, TimeNs) and now == 1_500_000_000
    assert now.nanoseconds == 1_500_000_000 and now.seconds == pytest.approx(1.5)
    stamp = now.to_msg()
    assert (stamp.sec, stamp.nanosec) == (1, 500_000_000)
    a.say('/s', 'x')
    clock_pub.publish(M.make('rosgraph_msgs/msg/Clock', clock=M.time_msg(2_000_000_001)))
    ctx.spin_until_idle()
    # the callback runs after the second /clock: it sees the latest sim time
    assert log == [('a', '/s', 'x', 2_000_000_001)]
    assert ctx.now_ns() == 2_000_000_001
    ctx2 = EmbeddedContext(start_time_ns=42)
    assert NodeBase('n', context=ctx2).get_clock().now() == 42


def test_use_sim_time_false_is_refused():
    ctx = EmbeddedContext(['--ros-args', '-p', 'use_sim_time:=false'])
    with pytest.raises(RosRuntimeError, match='simulated time'):
        NodeBase('n', context=ctx)
    assert ctx.node_names() == []
    with pytest.raises(ParamError, match="'use_sim_time'"):
        NodeBase('m', context=EmbeddedContext(['--ros-args', '-p', 'use_sim_time:=1']))


# -------------------------------------------------------------------- parameters

PARAMS = """\
/**:
  ros__parameters:
    rate: 1000
    gain: 2.0
    name: everyone
controller:
  ros__parameters:
    gain: 3.5
    joints: [hip, knee]
    weights: [1.0, 2.0]
"""


class Controller(NodeBase):
    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self.rate = self.declare_parameter('rate', 500).value
        self.gain = self.declare_parameter('gain', 1.0).value
        self.name_ = self.declare_parameter('name', 'me').value
        self.joints = self.declare_parameter('joints', ['a']).value
        self.weights = self.declare_parameter('weights', np.array([0.5])).value
        self.flag = self.declare_parameter('flag', False).value


def test_parameters_defaults_and_file_overrides(tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text(PARAMS)
    plain = Controller(context=EmbeddedContext())
    assert (plain.rate, plain.gain, plain.name_, plain.joints, plain.weights, plain.flag) == \
        (500, 1.0, 'me', ['a'], [0.5], False)
    assert plain.get_parameter('weights').type_ == 'double_array'
    ctx = EmbeddedContext(['prog', '--ros-args', '--params-file', str(f)])
    c = Controller(context=ctx)
    assert (c.rate, c.gain, c.name_, c.joints, c.weights, c.flag) == \
        (1000, 3.5, 'everyone', ['hip', 'knee'], [1.0, 2.0], False)
    p = c.get_parameter('gain')
    assert (p.name, p.value, p.type_) == ('gain', 3.5, 'double')
    assert c.has_parameter('rate') and not c.has_parameter('nope')
    with pytest.raises(ParamError, match="'nope' is not declared"):
        c.get_parameter('nope')
    with pytest.raises(ParamError, match='already declared'):
        c.declare_parameter('rate', 1)
    # another node in the same context sees only the wildcard section
    other = NodeBase('other', context=ctx)
    assert other.declare_parameter('gain', 0.0).value == 2.0
    # local args after global ones, constructor overrides last (rclpy's order)
    c2 = Controller(context=EmbeddedContext(['--ros-args', '--params-file', str(f)]),
                    args=['--ros-args', '-p', 'rate:=250', '-p', 'flag:=true'],
                    parameter_overrides={'gain': 9.0})
    assert (c2.rate, c2.gain, c2.flag) == (250, 9.0, True)


def test_wrong_type_override_names_the_parameter(tmp_path):
    f = tmp_path / 'bad.yaml'
    f.write_text('controller:\n  ros__parameters:\n    gain: 3\n')
    ctx = EmbeddedContext(['--ros-args', '--params-file', str(f)])
    with pytest.raises(ParamError) as err:
        Controller(context=ctx)
    msg = str(err.value)
    assert "'gain'" in msg and 'integer' in msg and 'double' in msg and str(f) in msg
    assert 'does not convert' in msg
    assert err.value.name == 'gain'
    with pytest.raises(ParamError, match="'rate'.*string.*integer"):
        Controller(context=EmbeddedContext(['--ros-args', '-p', 'rate:=fast']))
    with pytest.raises(ParamError, match="'weights'.*integer_array.*double_array"):
        Controller(context=EmbeddedContext(['--ros-args', '-p', 'weights:=[1, 2]']))
    with pytest.raises(ParamError, match='empty list'):
        NodeBase('n', context=EmbeddedContext()).declare_parameter('xs', [])
    with pytest.raises(ParamError, match='None'):
        NodeBase('n', context=EmbeddedContext()).declare_parameter('x', None)


# --------------------------------------------------------------------- messages


def test_make_fills_defaults_and_converts():
    js = M.make('sensor_msgs/msg/JointState', name=['hip', 'knee'], position=[0.1, 0.2],
                header={'stamp': M.time_msg(3_000_000_007), 'frame_id': 'base'})
    assert js.__msgtype__ == 'sensor_msgs/msg/JointState'
    assert js.position.dtype == np.float64 and list(js.position) == [0.1, 0.2]
    assert js.velocity.shape == (0,) and js.effort.dtype == np.float64
    assert M.time_ns(js.header.stamp) == 3_000_000_007 and js.header.frame_id == 'base'
    imu = M.make('sensor_msgs/msg/Imu')
    assert imu.orientation_covariance.shape == (9,) and imu.orientation.w == 0.0
    tf = M.make('tf2_msgs/msg/TFMessage', transforms=[
        {'child_frame_id': 'foot', 'transform': {'translation': {'x': 1}}}])
    assert tf.transforms[0].transform.translation.x == 1.0
    assert M.type_name_of(tf) == 'tf2_msgs/msg/TFMessage'
    with pytest.raises(MessageError, match="unknown field.*'positon'"):
        M.make('sensor_msgs/msg/JointState', positon=[1.0])
    with pytest.raises(MessageError, match='fixed array needs 9'):
        M.make('sensor_msgs/msg/Imu', orientation_covariance=[0.0] * 8)
    with pytest.raises(MessageError, match='does not fit a uint32'):
        M.make('std_msgs/msg/UInt32', data=1.5)
    with pytest.raises(MessageError, match='pkg/msg/Type'):
        M.make('JointState')
    with pytest.raises(MessageError, match='negative'):
        M.time_msg(-1)
    # every default message serializes
    ts = M.typestore()
    for t in ['sensor_msgs/msg/JointState', 'geometry_msgs/msg/PoseStamped',
              'std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/Image']:
        assert len(ts.serialize_cdr(M.make(t), t)) > 0


# ---------------------------------------------------------------------- run_node


# ------------------------------------------------------------ rclpy adapter (real rclpy)

needs_rclpy = pytest.mark.skipif(not R.rclpy_importable(), reason='rclpy is not installed')


@pytest.fixture
def rclpy_ctx(monkeypatch):
    """A private rclpy context, DDS on loopback in this test run's own domain."""
    import os

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@needs_rclpy
def test_rclpy_adapter_on_a_real_node(rclpy_ctx):
    n = NodeBase('ctl', context=rclpy_ctx, args=['--ros-args', '-p', 'a:=1'],
                 parameter_overrides={'gain': np.float64(2.0)})
    assert n.runtime == 'rclpy' and n.context is None and n.ros_node is not None
    assert n.get_fully_qualified_name() == '/ctl'
    assert n.ros_node.get_parameter('use_sim_time').value is True
    # a node off simulated time (the plant, the recorder) whatever the parameters say
    src = NodeBase('src', context=rclpy_ctx, args=['--ros-args', '-p', 'use_sim_time:=true'],
                   use_sim_time=False)
    assert src.ros_node.get_parameter('use_sim_time').value is False
    clock_readers = {i.node_name for i in n.ros_node.get_subscriptions_info_by_topic('/clock')}
    assert 'ctl' in clock_readers and 'src' not in clock_readers
    src.destroy_node()
    pub = n.create_publisher('sensor_msgs/JointState', 'joint_states', 5)
    assert pub.msg_type == 'sensor_msgs/msg/JointState' and pub.qos_depth == 5
    info = n.ros_node.get_publishers_info_by_topic('/joint_states')
    # (discovery carries no depth: the publisher's own profile does)
    assert len(info) == 1 and info[0].qos_profile.reliability.name == 'RELIABLE'
    assert pub._pub.qos_profile.depth == 5
    assert info[0].topic_type == 'sensor_msgs/msg/JointState'
    sub = n.create_subscription('std_msgs/msg/String', 'x', print,
                                QosProfile(depth=1, reliability='best_effort'))
    (si,) = n.ros_node.get_subscriptions_info_by_topic('/x')
    assert si.qos_profile.reliability.name == 'BEST_EFFORT' and sub.get_publisher_count() == 0
    assert n.declare_parameter('a', 5).value == 1             # the -p rule wins
    assert n.declare_parameter('gain', 1.0).value == 2.0      # the override wins
    p = n.declare_parameter('weights', np.array([1.0, 2.0]))
    assert (p.value, p.type_) == ([1.0, 2.0], 'double_array')
    with pytest.raises(ParamError, match="'a'"):
        NodeBase('ctl2', context=rclpy_ctx, args=['--ros-args', '-p', 'a:=x']) \
            .declare_parameter('a', 1)
    with pytest.raises(ParamError, match='not declared'):
        n.get_parameter('zzz')
    assert n.get_clock().now() == 0                             # sim time before /clock
    with pytest.raises(RosRuntimeError, match='raw'):
        NodeBase('e', context=EmbeddedContext()).create_subscription(
            'std_msgs/msg/String', 'x', print, raw=True)
    n.destroy_node()
    n.destroy_node()                                            # idempotent


@needs_rclpy
def test_run_node_reports_a_bad_parameter(monkeypatch, capsys):
    import os

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    from vla_biped.nodes.plant_node import PlantNode

    assert run_node(PlantNode, ['plant', '--ros-args', '-p', 'duration_s:=-1.0']) == 1
    err = capsys.readouterr().err
    assert "parameter 'duration_s' must be positive, got -1.0" in err


@needs_rclpy
def test_make_on_rclpy_takes_instances_and_dicts():
    """The rclpy path of make(): nested dicts, message instances (also in sequences), and a
    missing message package named."""
    from diagnostic_msgs.msg import KeyValue

    kv = KeyValue(key='k', value='v')
    msg = M.make('diagnostic_msgs/DiagnosticStatus', 'rclpy', name='x',
                 values=[kv, KeyValue(key='a', value='b')])
    assert msg.values[0] is kv and msg.name == 'x'
    msg = M.make('diagnostic_msgs/DiagnosticStatus', 'rclpy',
                 values=[{'key': 'k', 'value': 'v'}])
    assert type(msg.values[0]) is KeyValue and msg.values[0].value == 'v'
    js = M.make('sensor_msgs/msg/JointState', 'rclpy', name=['a'], position=[0.5],
                header={'stamp': {'sec': 1, 'nanosec': 2}, 'frame_id': 'w'})
    assert (js.header.stamp.nanosec, js.header.frame_id, list(js.position)) == (2, 'w', [0.5])
    with pytest.raises(MessageError, match="unknown field 'nope'"):
        M.make('std_msgs/msg/String', 'rclpy', nope=1)
    with pytest.raises(MessageError, match="package 'tf2_msgs' is not installed"):
        M.make('tf2_msgs/msg/TFMessage', 'rclpy')
    assert M.rclpy_available('std_msgs/msg/String')
    assert not M.rclpy_available('tf2_msgs/msg/TFMessage')
