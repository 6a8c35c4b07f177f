"""The nodes one by one: topic table and docs, wire format, parameters and the params file,
entry points and the launch file (with stand-in launch modules)."""

import dataclasses
import importlib.util
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from vla_biped.nodes import topics as T
from vla_biped.nodes.controller_node import ControllerNode, control_overrides
from vla_biped.nodes.graph import RobotStatePublisher, default_params_file, run_graph
from vla_biped.nodes.plant_node import PlantNode
from vla_biped.nodes.recorder_node import RecorderNode
from vla_biped.nodes.vision_node import VisionNode
from biped_sim.frames import matrix_from_quat, quat_axis_angle, quat_from_matrix
from vla_biped.nodes.wire import SERIALIZERS, Wire
from vla_biped.ros import ParamError
from vla_biped.ros.messages import is_known, typestore
from vla_biped.ros.runtime import EmbeddedContext
from biped_control.params import control_params

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'params.yaml'


# ------------------------------------------------------------------ the topic table


def test_topic_table_is_consistent(model):
    assert [j.name for j in model.body.joints] == list(T.JOINT_NAMES)
    names = [t.name for t in T.TOPICS]
    assert len(names) == len(set(names))
    for t in T.TOPICS:
        assert is_known(t.type), t.type
        assert t.publishers and all(p in T.NODES for p in t.publishers), t.name
        assert all(s in T.NODES or s == '*' for s in t.subscribers), t.name
        assert t.rate in ('step', 'control', 'change', 'event', 'once', 'decimated', 'vision')
        assert (t.rate == 'decimated') == bool(t.rate_param) == (t.rate_default > 0)
        assert t.description
    for n in T.NODES:
        assert n in T.NODE_ROLES


def test_docs_topics_md_is_generated_from_the_table():
    text = (ROOT / 'docs' / 'topics.md').read_text()
    assert text == T.markdown(), 'regenerate: python -m vla_biped.nodes.topics > docs/topics.md'
    for t in T.TOPICS:
        assert f'`{t.name}`' in text and f'`{t.type}`' in text


# ------------------------------------------------------------------------- the wire


def _messages():
    w = Wire()
    rng = np.random.default_rng(7)
    out = []
    for fr in ('', 'w', 'world', 'left_toe', 'abcdefg'):
        for n in (0, 1, 5, 16):
            names = [f'j{i}' * (i % 3 + 1) for i in range(n)]
            out.append(('sensor_msgs/msg/JointState', w.joint_state(
                123456789012 + n, fr, names, rng.normal(size=n), rng.normal(size=n),
                rng.normal(size=n) if n % 2 else [])))
        out.append(('geometry_msgs/msg/PoseStamped',
                    w.pose_stamped(5, fr, rng.normal(size=3), rng.normal(size=4))))
        out.append(('geometry_msgs/msg/PoseWithCovarianceStamped', w.pose_cov_stamped(
            5, fr, rng.normal(size=3), rng.normal(size=4), rng.normal(size=36))))
        out.append(('geometry_msgs/msg/WrenchStamped', w.wrench_stamped(7, fr, rng.normal(size=3))))
        out.append(('geometry_msgs/msg/PointStamped', w.point_stamped(7, fr, rng.normal(size=3))))
        out.append(('std_msgs/msg/String', w.string(fr * 3)))
        out.append(('tf2_msgs/msg/TFMessage', w.tf([
            (1, fr, 'pelvis' + fr, rng.normal(size=3), rng.normal(size=4)),
            (2, 'a', 'bcd', (1, 2, 3), (0, 0, 0, 1))])))
        out.append(('tf2_msgs/msg/TFMessage', w.tf([])))
        for k in (0, 1, 3):
            out.append(('std_msgs/msg/Float64MultiArray', w.float64_array(
                rng.normal(size=2 * k), [(fr + 'x' * i, 1, 1) for i in range(k)])))
    out.append(('rosgraph_msgs/msg/Clock', w.clock(10**10 + 7)))
    return out


def test_fast_cdr_is_byte_identical_to_the_typestore():
    ts = typestore()
    msgs = _messages()
    assert {tn for tn, _ in msgs} == set(SERIALIZERS)
    for tn, m in msgs:
        assert SERIALIZERS[tn](m) == bytes(ts.serialize_cdr(m, tn)), tn
        back = ts.deserialize_cdr(SERIALIZERS[tn](m), tn)
        assert type(back) is type(m)


def test_wire_builds_what_make_builds():
    from vla_biped.ros.messages import make, time_msg

    w = Wire()
    a = w.joint_state(1_500_000_000, 'x', ['a', 'b'], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    b = make('sensor_msgs/msg/JointState', header={'stamp': time_msg(1_500_000_000),
                                                   'frame_id': 'x'},
             name=['a', 'b'], position=[1.0, 2.0], velocity=[3.0, 4.0], effort=[5.0, 6.0])
    ts = typestore()
    assert bytes(ts.serialize_cdr(a, a.__msgtype__)) == bytes(ts.serialize_cdr(b, b.__msgtype__))
    d = w.diagnostic(1, 'command_timeout', 'late', 'plant', {'t_ns': 5})
    assert d.level == 1 and d.values[0].key == 't_ns' and d.values[0].value == '5'
    ts.serialize_cdr(d, d.__msgtype__)


def test_quaternions(rng):
    from biped_sim.kinematics import rotation

    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = rotation(axis, rng.uniform(-3.1, 3.1))
        q = quat_from_matrix(R)
        assert np.allclose(matrix_from_quat(q), R, atol=1e-12) and q[3] >= 0
        ang = rng.uniform(-3, 3)
        assert np.allclose(matrix_from_quat(quat_axis_angle(axis, ang)), rotation(axis, ang),
                           atol=1e-12)


# ---------------------------------------------------------------------- parameters


def _node_defaults(model, tmp_path, args):
    ctx = EmbeddedContext(args)
    nodes = [PlantNode(context=ctx, model=model), ControllerNode(context=ctx, model=model),
             VisionNode(context=ctx),
             RecorderNode(context=ctx, parameter_overrides={'bag_path': str(tmp_path / 'b')}),
             RobotStatePublisher(context=ctx, parameter_overrides={'robot_description': '<r/>'})]
    out = {n.get_name(): {k: p.value for k, p in n._impl.parameters.items()} for n in nodes}
    nodes[3].close()
    return out


def test_params_file_equals_the_declared_defaults(model, tmp_path):
    assert default_params_file() == PARAMS
    data = yaml.safe_load(PARAMS.read_text())
    assert set(data) == {'/**'} | (set(T.NODES))
    plain = _node_defaults(model, tmp_path / 'a', [])
    filed = _node_defaults(model, tmp_path / 'b', ['--ros-args', '--params-file', str(PARAMS)])
    filed['recorder'].pop('bag_path'), plain['recorder'].pop('bag_path')
    filed['robot_state_publisher'].pop('publish_frequency')
    plain['robot_state_publisher'].pop('publish_frequency')   # ROS default 20 Hz, the file 100
    assert filed == plain
    for node, sec in data.items():
        for name, value in sec['ros__parameters'].items():
            if node == 'robot_state_publisher' or name == 'bag_path':
                continue        # set on purpose / overridden by this test
            targets = plain if node == '/**' else {node: plain[node]}
            hits = [v[name] for v in targets.values() if name in v]
            assert hits and all(h == value for h in hits), (node, name)


def test_controller_parameters_reproduce_control_params(model):
    cfg = model.config
    ctx = EmbeddedContext([])
    for case in (1, 5):
        ref = control_params(cfg, case=case)
        a = ControllerNode(context=ctx, model=model, node_name=f'c{case}',
                           parameter_overrides={'case': case}).params
        b = ControllerNode(context=ctx, model=model, node_name=f'o{case}',
                           parameter_overrides=control_overrides(ref)).params
        assert a == ref and b == ref


def _bad(tmp_path, text):
    f = tmp_path / 'bad.yaml'
    f.write_text(text)
    return ['--ros-args', '--params-file', str(f)]


def test_bad_params_file_names_the_parameter(model, tmp_path):
    params = control_params(model.config, case=4)
    with pytest.raises(ParamError, match="control_period") as e:
        run_graph(model, params, 10**7, None, record=False,
                  ros_args=_bad(tmp_path, 'plant:\n  ros__parameters:\n    control_period: 1\n'))
    assert e.value.name == 'control_period' and 'bad.yaml:3' in str(e.value)
    with pytest.raises(ParamError, match="timeout_policy") as e:
        run_graph(model, params, 10**7, None, record=False,
                  ros_args=_bad(tmp_path, 'plant:\n  ros__parameters:\n    timeout_policy: wait\n'))
    assert e.value.name == 'timeout_policy'
    with pytest.raises(ParamError, match="control_period.*multiple"):
        run_graph(model, params, 10**7, None, record=False, control_period_s=3e-4)
    with pytest.raises(ParamError, match="'mode'"):
        VisionNode(context=EmbeddedContext([]), parameter_overrides={'mode': 'lidar'})
    with pytest.raises(ParamError, match="'frame_rate_hz'.*multiple of the sampling time") as e:
        VisionNode(context=EmbeddedContext([]), model=model,
                   parameter_overrides={'mode': 'camera', 'frame_rate_hz': 30.0})
    assert e.value.name == 'frame_rate_hz'
    with pytest.raises(ParamError, match="'estimate_policy'"):
        ControllerNode(context=EmbeddedContext([]), model=model,
                       parameter_overrides={'head_source': 'estimate', 'estimate_policy': 'guess'})
    with pytest.raises(ParamError, match='case'):
        ControllerNode(context=EmbeddedContext([]), model=model,
                       parameter_overrides={'case': 9})
    with pytest.raises(ParamError, match='bad.yaml'):
        EmbeddedContext(_bad(tmp_path, 'plant:\n  duration_s: 1.0\n'))


def test_control_period_zero_order_hold(model):
    """A controller every 4 periods: the plant holds each command for 4 periods."""
    params = control_params(model.config, case=5)
    params = dataclasses.replace(params, kp=tuple(k * 0.1 for k in params.kp))
    summary, res = run_graph(model, params, 20_000_000, None, record=False, keep_torques=True,
                             control_period_s=8e-4)
    tau = res.torques
    assert len(tau) == 100
    for k in range(0, 100, 4):
        assert all(np.array_equal(tau[k], tau[k + i]) for i in range(1, 4))
    assert not np.array_equal(tau[0], tau[4])


# -------------------------------------------------------------------- entry points


def test_entry_points(monkeypatch, tmp_path):
    """Each console script is its node module's main(), the thin rclpy main of run_node: a
    node that cannot start says why and exits 1."""
    import os

    from vla_biped.ros.runtime import rclpy_importable

    text = (ROOT / 'setup.py').read_text()
    for name in ('plant', 'vision', 'controller', 'recorder'):
        assert f"'{name} = vla_biped.nodes.{name}_node:main'" in text
    if not rclpy_importable():
        pytest.skip('rclpy is not installed')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    monkeypatch.chdir(tmp_path)
    from vla_biped.nodes import controller_node, plant_node, recorder_node, vision_node

    base = ['x', '--ros-args', '--params-file', str(PARAMS)]
    assert plant_node.main(base + ['-p', 'plant:timeout_policy:=maybe']) == 1
    assert vision_node.main(base + ['-p', 'vision:mode:=sonar']) == 1
    assert controller_node.main(base + ['-p', 'controller:head_source:=radar']) == 1
    (tmp_path / 'taken').mkdir()
    (tmp_path / 'taken' / 'x.txt').write_text('x')
    assert recorder_node.main(base + ['-p', 'recorder:bag_path:=taken']) == 1


# ---------------------------------------------------------------------- launch file


class _Rec:
    """Stand-in of a launch action: remembers its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_launch(monkeypatch):
    mods = {}

    def mod(name, **attrs):
        m = types.ModuleType(name)
        for k, v in attrs.items():
            setattr(m, k, v)
        mods[name] = m
        monkeypatch.setitem(sys.modules, name, m)
        return m

    classes = {n: type(n, (_Rec,), {}) for n in (
        'LaunchDescription', 'DeclareLaunchArgument', 'EmitEvent', 'ExecuteProcess',
        'RegisterEventHandler', 'OnProcessExit', 'Shutdown', 'LaunchConfiguration', 'Node',
        'ParameterValue')}
    mod('launch', LaunchDescription=classes['LaunchDescription'])
    mod('launch.actions', **{k: classes[k] for k in ('DeclareLaunchArgument', 'EmitEvent',
                                                     'ExecuteProcess', 'RegisterEventHandler')})
    mod('launch.event_handlers', OnProcessExit=classes['OnProcessExit'])
    mod('launch.events', Shutdown=classes['Shutdown'])
    mod('launch.substitutions', LaunchConfiguration=classes['LaunchConfiguration'])
    mod('launch_ros')
    mod('launch_ros.actions', Node=classes['Node'])
    mod('launch_ros.parameter_descriptions', ParameterValue=classes['ParameterValue'])
    mod('ament_index_python')
    mod('ament_index_python.packages', get_package_share_directory=lambda pkg: f'/share/{pkg}')
    return classes


def test_launch_file_structure(monkeypatch, model):
    classes = _stub_launch(monkeypatch)
    spec = importlib.util.spec_from_file_location('walk_launch', ROOT / 'launch' / 'walk.launch.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    assert isinstance(ld, classes['LaunchDescription'])
    actions = ld.args[0]
    nodes = [a for a in actions if isinstance(a, classes['Node'])]
    by_name = {n.kwargs['name']: n.kwargs for n in nodes}
    assert set(by_name) == set(T.NODES) - {'recorder'}
    for n in ('plant', 'vision', 'controller'):
        assert by_name[n]['package'] == 'vla_biped' and by_name[n]['executable'] == n
        params = by_name[n]['parameters']
        assert isinstance(params[0], classes['LaunchConfiguration'])
        assert params[0].args == ('params_file',)
        # every node but the clock's source runs on simulated time
        assert ({'use_sim_time': True} in params) == (n != 'plant')
    rsp = by_name['robot_state_publisher']
    assert rsp['package'] == 'robot_state_publisher'
    assert {'robot_description': __import__('biped_sim.urdf', fromlist=['x']).urdf_string(model)} \
        in rsp['parameters']
    rec = [a for a in actions if isinstance(a, classes['ExecuteProcess'])]
    assert len(rec) == 1
    cmd = rec[0].kwargs['cmd']
    assert cmd[:6] == ['ros2', 'bag', 'record', '-s', 'mcap', '--use-sim-time']
    assert set(c for c in cmd if isinstance(c, str) and c.startswith('/')) == set(T.TOPIC_BY_NAME)
    args = {a.args[0]: a.kwargs.get('default_value') for a in actions
            if isinstance(a, classes['DeclareLaunchArgument'])}
    assert args['params_file'] == '/share/vla_biped/config/params.yaml'
    handler = [a for a in actions if isinstance(a, classes['RegisterEventHandler'])][0]
    on_exit = handler.args[0]
    assert on_exit.kwargs['target_action'].kwargs['name'] == 'plant'
    assert isinstance(on_exit.kwargs['on_exit'][0].kwargs['event'], classes['Shutdown'])
