"""ROS 2 parameter files and --ros-args with rcl/rclpy Jazzy's typing and precedence."""

import math

import numpy as np
import pytest

from vla_biped.ros import ParamError, RosRuntimeError
from vla_biped.ros import params as P
from vla_biped.ros.runtime import EmbeddedContext, NodeBase


def values(overrides, fqn):
    return {k: o.value for k, o in overrides.for_node(fqn).items()}


def parse(text):
    return P.ParamOverrides().add_yaml(text, 'test.yaml')


# --------------------------------------------------------------------- scalar typing


@pytest.mark.parametrize('text, expected', [
    ('true', True), ('True', True), ('TRUE', True), ('yes', True), ('on', True), ('y', True),
    ('Y', True), ('false', False), ('Off', False), ('n', False), ('NO', False),
    ('42', 42), ('-7', -7), ('+3', 3), ('0x1F', 31), ('010', 8), ('0', 0),
    ('1.5', 1.5), ('1e3', 1000.0), ('1.0e3', 1000.0), ('.5', 0.5), ('-2.', -2.0),
    ('08', 8.0), ('0x1p3', 8.0), ('.inf', math.inf), ('-.Inf', -math.inf),
    ('99999999999999999999', 1e20),
    ('hello', 'hello'), ('null', 'null'), ('~', '~'), ('1_000', '1_000'), ('0b101', '0b101'),
    ('1.2.3', '1.2.3'), ('yes please', 'yes please'),
])
def test_scalars_follow_rcl_yaml_param_parser(text, expected):
    got = P.resolve_scalar(text)
    assert type(got) is type(expected)
    assert got == expected


def test_nan_and_quoted_and_tagged_scalars():
    assert math.isnan(P.resolve_scalar('.nan')) and math.isnan(P.resolve_scalar('nan'))
    o = parse("""
n:
  ros__parameters:
    a: "5"
    b: '1.5'
    c: !!str true
    d: 5
    e: 1e3
""")
    assert values(o, '/n') == {'a': '5', 'b': '1.5', 'c': 'true', 'd': 5, 'e': 1000.0}


# ------------------------------------------------------------------ file structure

FILE = """\
/**:
  ros__parameters:
    rate: 1000
    gains:
      kp: 50.0
      kd: 2.0
    frames: [base, foot]
    mask: [true, false]
    ids: [1, 2, 3]
controller:
  ros__parameters:
    gains:
      kp: 80.0
sim:
  physics:
    ros__parameters:
      dt: 0.0005
/sim/*:
  ros__parameters:
    in_sim: true
"""


def test_wildcard_node_sections_namespaces_and_dotted_names():
    o = parse(FILE)
    assert values(o, '/controller') == {
        'rate': 1000, 'gains.kp': 80.0, 'gains.kd': 2.0, 'frames': ['base', 'foot'],
        'mask': [True, False], 'ids': [1, 2, 3]}
    phys = values(o, '/sim/physics')
    assert phys['dt'] == 0.0005 and phys['in_sim'] is True and phys['gains.kp'] == 50.0
    assert 'in_sim' not in values(o, '/other')
    assert 'in_sim' not in values(o, '/sim/a/b')  # '/*' is one level only
    assert values(o, '/ns/deep/node')['rate'] == 1000  # '/**' any depth
    o2 = P.ParamOverrides().add_yaml('/ns/**:\n  ros__parameters: {x: 1}\n')
    assert values(o2, '/ns/a/b') == {'x': 1} and values(o2, '/ns/a') == {'x': 1}
    assert values(o2, '/other/a') == {}
    assert o.for_node('/controller')['gains.kp'].source == 'test.yaml:13'


def test_precedence_is_first_seen_entry_order_like_rclpy():
    node_after = '/**:\n  ros__parameters: {g: 1.0}\nn:\n  ros__parameters: {g: 2.0}\n'
    node_before = 'n:\n  ros__parameters: {g: 2.0}\n/**:\n  ros__parameters: {g: 1.0}\n'
    assert values(parse(node_after), '/n') == {'g': 2.0}
    assert values(parse(node_before), '/n') == {'g': 1.0}  # as rclpy: later entry wins


def test_ros_args_order_files_and_p_rules(tmp_path):
    a = tmp_path / 'a.yaml'
    a.write_text('/**:\n  ros__parameters: {g: 1.0, h: 1}\nn:\n  ros__parameters: {g: 2.0}\n')
    b = tmp_path / 'b.yaml'
    b.write_text('/**:\n  ros__parameters: {h: 5}\n')
    args = P.parse_ros_args(['prog', 'user', '--ros-args', '--params-file', str(a),
                             '--params-file', str(b), '-p', 'h:=7', '--param', 'k:=[1.5, 2.5]',
                             '-p', 'n:g:=3.0', '--', 'tail'])
    assert args.user_args == ['prog', 'user', 'tail']
    assert args.params.files == [str(a), str(b)]
    assert values(args.params, '/n') == {'g': 3.0, 'h': 7, 'k': [1.5, 2.5]}
    # '-p g:=9.0' goes to the '/**' entry, which a.yaml created before its 'n' entry:
    # the node section still wins (rcl + rclpy behaviour, documented)
    args = P.parse_ros_args(['--ros-args', '--params-file', str(a), '-p', 'g:=9.0'])
    assert values(args.params, '/n')['g'] == 2.0
    assert values(args.params, '/m')['g'] == 9.0
    args = P.parse_ros_args(['--ros-args', '-p', 'g:=9.0', '--params-file', str(a)])
    assert values(args.params, '/n')['g'] == 2.0
    assert values(args.params, '/m')['g'] == 1.0  # the file came later
    args = P.parse_ros_args(['--ros-args', '-p', 's:=hello world', '-p', 'b:=on',
                             '-p', 'e:=""', '--log-level', 'debug', '--enable-rosout-logs'])
    assert values(args.params, '/x') == {'s': 'hello world', 'b': True, 'e': ''}
    assert args.log_level == 'debug'


def test_ros_args_errors(tmp_path):
    with pytest.raises(RosRuntimeError, match="unknown ROS argument '--bogus'"):
        P.parse_ros_args(['--ros-args', '--bogus'])
    with pytest.raises(ParamError, match='needs a value'):
        P.parse_ros_args(['--ros-args', '-p'])
    with pytest.raises(ParamError, match="must be 'name:=value'"):
        P.parse_ros_args(['--ros-args', '-p', 'gain=1'])
    with pytest.raises(ParamError, match='invalid parameter name'):
        P.parse_ros_args(['--ros-args', '-p', '1x:=1'])
    with pytest.raises(ParamError, match='has no value'):
        P.parse_ros_args(['--ros-args', '-p', 'x:='])
    with pytest.raises(ParamError, match='one type'):
        P.parse_ros_args(['--ros-args', '-p', 'x:=[1, 2.5]'])
    with pytest.raises(ParamError, match='scalar or sequence'):
        P.parse_ros_args(['--ros-args', '-p', 'x:={a: 1}'])
    with pytest.raises(ParamError, match='cannot read params file'):
        P.parse_ros_args(['--ros-args', '--params-file', str(tmp_path / 'missing.yaml')])
    # arguments outside --ros-args are the program's own
    assert P.parse_ros_args(['-p', 'x']).user_args == ['-p', 'x']


# -------------------------------------------------------------------- bad files


@pytest.mark.parametrize('text, match', [
    ('- a\n- b\n', 'must be a mapping of node names'),
    ('node:\n  gain: 1.0\n', r"test.yaml:2: key 'gain'.*unknown structure.*'node/gain'"),
    ('node:\n  ros__parameters:\n    - 1\n', "'ros__parameters' of node '/node' must be a mapping"),
    ('ros__parameters:\n  a: 1\n', 'no node name above ros__parameters'),
    ('node: 3\n', r"key 'node'.*not a node name followed by ros__parameters"),
    ('n:\n  ros__parameters:\n    a: [1, 2.5]\n',
     r"test.yaml:3: parameter 'a'.*one type.*'2.5' at line 3 is double"),
    ('n:\n  ros__parameters:\n    a: []\n', r"'a' is an empty sequence"),
    ('n:\n  ros__parameters:\n    a:\n', r"test.yaml:3: parameter 'a' has no value"),
    ('n:\n  ros__parameters:\n    a: [[1], [2]]\n', 'no nesting'),
    ('n:\n  ros__parameters:\n    a: &x 1\n    b: *x\n', 'aliases'),
    ('n:\n  ros__parameters:\n    a: [1\n', 'not valid YAML'),
    ('n:\n  ros__parameters:\n', 'must be a mapping'),
])
def test_bad_files_give_clear_errors(text, match):
    with pytest.raises(ParamError, match=match) as err:
        parse(text)
    assert 'test.yaml' in str(err.value)


def test_bad_file_error_names_the_path(tmp_path):
    f = tmp_path / 'broken.yaml'
    f.write_text('controller:\n  gain: 2.0\n')
    with pytest.raises(ParamError, match=f'{f}:2') as err:
        P.load_params_file(f)
    assert err.value.source == str(f)
    ok = tmp_path / 'ok.yaml'
    ok.write_text('controller:\n  ros__parameters: {gain: 2.0}\n')
    assert P.params_for_node(ok, '/controller') == {'gain': 2.0}
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    assert P.params_for_node(empty, '/controller') == {}


# ------------------------------------------------------------------ declared types


@pytest.mark.parametrize('default, ros_type', [
    (True, 'bool'), (3, 'integer'), (3.0, 'double'), ('s', 'string'),
    ([True], 'bool_array'), ([1, 2], 'integer_array'), ((1.0, 2.0), 'double_array'),
    (['a'], 'string_array'), (np.float64(1.0), 'double'), (np.int32(4), 'integer'),
    (np.bool_(True), 'bool'), (np.array([1.0, 2.0]), 'double_array'),
    (np.array([1, 2]), 'integer_array'),
])
def test_type_of_defaults(default, ros_type):
    assert P.type_of(default) == ros_type


@pytest.mark.parametrize('default', [None, [], [1, 2.0], [True, 1], b'x', {'a': 1}, [[1]]])
def test_untypeable_defaults(default):
    with pytest.raises(ParamError):
        P.type_of(default, name='p')


@pytest.mark.parametrize('declared, override, ok, value', [
    (1.0, '2.0', True, 2.0), (1.0, '2', False, None), (1.0, '1e3', True, 1000.0),
    (1, '2', True, 2), (1, '2.0', False, None), (True, 'false', True, False),
    (True, '1', False, None), ('s', 'x', True, 'x'), ('s', '5', False, None),
    ('s', '"5"', True, '5'), ([1.0], '[1.0, 2.0]', True, [1.0, 2.0]),
    ([1.0], '[1, 2]', False, None), ([1], '[1, 2]', True, [1, 2]),
    (['a'], '[b, c]', True, ['b', 'c']), (['a'], '[1]', False, None),
    ([True], '[true, no]', True, [True, False]), (1.0, '[1.0]', False, None),
])
def test_override_types_are_never_converted(declared, override, ok, value):
    ctx = EmbeddedContext(['--ros-args', '-p', f'p:={override}'])
    node = NodeBase('n', context=ctx)
    if ok:
        p = node.declare_parameter('p', declared)
        # the override's own value and type, never the default's
        assert p.type_ == P.type_of(declared)
        assert p.value == value and p.value != declared
        assert type(p.value) is type(value)
    else:
        with pytest.raises(ParamError) as err:
            node.declare_parameter('p', declared)
        assert "'p'" in str(err.value) and P.type_of(declared) in str(err.value)
        assert err.value.name == 'p'


def test_int_for_double_message_explains():
    with pytest.raises(ParamError) as err:
        P.check_override('kp', 'double', 1, 'f.yaml:3', default=50.0)
    msg = str(err.value)
    assert msg.startswith("parameter 'kp': f.yaml:3 gives 1 of type integer (int)")
    assert 'declared with default 50.0 as double (float)' in msg
    assert 'write 1.0' in msg


def test_overrides_for_undeclared_parameters_are_ignored():
    ctx = EmbeddedContext(['--ros-args', '-p', 'unused:=3'])
    node = NodeBase('n', context=ctx)
    assert not node.has_parameter('unused')
    assert node.declare_parameter('used', 1).value == 1
