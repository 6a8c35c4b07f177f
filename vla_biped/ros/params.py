"""ROS 2 parameters for the embedded runtime, with the typing and precedence of rcl/rclpy Jazzy.

Parameter files
---------------
A params file is what ``--ros-args --params-file FILE`` takes::

    /**:                       # every node
      ros__parameters:
        control_rate: 1000
        gains: {kp: 50.0, kd: 2.0}      # nested maps give dotted names: gains.kp
    controller:                # the node /controller (same as /controller:)
      ros__parameters:
        gains:
          kp: 80.0
    /sim/*:                    # one namespace level (rclpy: "/*" -> "(/\\w+)")
      ros__parameters: {...}
    sim:                       # nesting = namespaces: the node /sim/physics
      physics:
        ros__parameters: {...}

Keys above ``ros__parameters`` are node names (joined with ``/``, a leading ``/`` added);
``*`` matches one name token and ``**`` any number of them.  A key whose value is not a
mapping before ``ros__parameters`` is reached, a sequence there, a YAML alias, an empty
value or an empty sequence is a :class:`ParamError` naming the file, line and key.

Scalar typing (rcl_yaml_param_parser ``get_value``, not PyYAML's resolver)
--------------------------------------------------------------------------
A quoted scalar or one tagged ``!!str`` is a string.  Otherwise, in this order:
``true/True/TRUE/yes/Yes/YES/on/On/ON/y/Y`` (and the false forms) are bools; text that
``strtoll(…, 0)`` reads whole is an integer (so ``0x10`` is 16 and ``010`` is 8); text that
``strtod`` reads whole (``1e3``, ``.5``, ``inf``, ``nan``, ``.inf``...) is a double; anything
else, ``null`` and ``~`` included, is a string.  A sequence takes the type of its first
element and every element must have that type (``[1, 2.5]`` is an error).

Declared types and overrides (rclpy Jazzy, ``Node.declare_parameters`` and
``Node._apply_descriptor``)
------------------------------------------------------------------------------------------
A declared parameter is statically typed by its default: bool, integer (int), double
(float), string (str), bool_array, integer_array, double_array, string_array.  An override
of another type is rejected -- rclpy raises ``InvalidParameterTypeException`` -- and **no
conversion is made, not even integer to double**: ``gain: 1`` for a parameter declared with
``1.0`` is an error there, so it is a :class:`ParamError` here naming the parameter, both
types and where the value came from.  An empty list default has no type (rclpy would infer
BYTE_ARRAY, which no params file can override) and is refused.

Precedence (rcl ``rcl_parse_arguments`` + rclpy ``_populate_node_parameters_from_rcl_params``)
---------------------------------------------------------------------------------------------
All ``--params-file`` files and ``-p`` rules of one argument list go, in argv order, into
one table of node-name entries; an entry is created where its node name is *first* seen
and later values for the same (entry, parameter) replace earlier ones.  A node takes the
entries that match its fully qualified name in that first-seen order, each overwriting the
last.  Hence: with the usual layout (``/**`` first, node sections after it) the node
section wins over the wildcard; a node section written *before* ``/**`` loses to it; and
``-p name:=v`` is stored in the ``/**`` entry, so it loses to a node section of a params
file in which ``/**`` appeared before that section (use ``-p node:name:=v`` there).
Global arguments (the context's) come before the node's own arguments, and the node
constructor's ``parameter_overrides`` come last.  Overrides for parameters a node never
declares are ignored, as in rclpy.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import yaml

from vla_biped.ros import ParamError, RosRuntimeError

PARAMS_KEY = 'ros__parameters'

BOOL = 'bool'
INTEGER = 'integer'
DOUBLE = 'double'
STRING = 'string'
BOOL_ARRAY = 'bool_array'
INTEGER_ARRAY = 'integer_array'
DOUBLE_ARRAY = 'double_array'
STRING_ARRAY = 'string_array'

#: ROS 2 parameter type name -> Python spelling, for messages.
PY_NAMES = {
    BOOL: 'bool', INTEGER: 'int', DOUBLE: 'float', STRING: 'str',
    BOOL_ARRAY: 'bool[]', INTEGER_ARRAY: 'int[]', DOUBLE_ARRAY: 'float[]',
    STRING_ARRAY: 'str[]',
}
_ARRAY_OF = {BOOL: BOOL_ARRAY, INTEGER: INTEGER_ARRAY, DOUBLE: DOUBLE_ARRAY, STRING: STRING_ARRAY}

_TRUE = {'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'}
_FALSE = {'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'}
_STR_TAG = 'tag:yaml.org,2002:str'
_INT64_MIN, _INT64_MAX = -(2 ** 63), 2 ** 63 - 1


def describe_type(type_name: str) -> str:
    """``double (float)`` style spelling of a parameter type."""
    return f'{type_name} ({PY_NAMES.get(type_name, "?")})'


# ------------------------------------------------------------------------- value typing


def _normalize(value):
    """Python value of ``value`` (numpy scalars and arrays become bool/int/float/str/list)."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None
    if np is not None:
        if isinstance(value, np.ndarray):
            return [_normalize(v) for v in value.tolist()]
        if isinstance(value, np.bool_):
            return bool(value)
        if isinstance(value, np.integer):
            return int(value)
        if isinstance(value, np.floating):
            return float(value)
        if isinstance(value, np.str_):
            return str(value)
    if isinstance(value, (list, tuple)):
        return [_normalize(v) for v in value]
    try:
        import array

        if isinstance(value, array.array):
            return value.tolist()
    except ImportError:  # pragma: no cover
        pass
    return value


def type_of(value, *, name: Optional[str] = None, source: Optional[str] = None) -> str:
    """ROS 2 parameter type of ``value`` (as rclpy's ``Parameter.Type.from_parameter_value``)."""
    value = _normalize(value)
    where = f"parameter '{name}'" if name else 'parameter value'
    if source:
        where += f' ({source})'
    if value is None:
        raise ParamError(f'{where}: None has no parameter type; give a typed default',
                         name=name, source=source)
    if isinstance(value, bool):
        return BOOL
    if isinstance(value, int):
        return INTEGER
    if isinstance(value, float):
        return DOUBLE
    if isinstance(value, str):
        return STRING
    if isinstance(value, list):
        if not value:
            raise ParamError(
                f'{where}: an empty list has no element type (rclpy would infer byte_array, '
                'which no params file can override); give a non-empty default',
                name=name, source=source)
        kinds = {type_of(v, name=name, source=source) if not isinstance(v, list) else 'list'
                 for v in value}
        if len(kinds) == 1 and next(iter(kinds)) in _ARRAY_OF:
            return _ARRAY_OF[next(iter(kinds))]
        raise ParamError(
            f'{where}: a list parameter needs elements of one type (bool, int, float or str), '
            f'got {sorted(kinds)} in {value!r}', name=name, source=source)
    raise ParamError(f'{where}: {value!r} of type {type(value).__name__} is not a ROS 2 '
                     'parameter type', name=name, source=source)


def normalize_value(value, *, name=None, source=None) -> Tuple[Any, str]:
    """``(python_value, ros_type)`` of ``value``; lists come back as lists."""
    value = _normalize(value)
    return value, type_of(value, name=name, source=source)


def check_override(name: str, declared_type: str, value, source: str, default=None):
    """``value`` if its type is ``declared_type``; else a :class:`ParamError` (no conversion)."""
    value, got = normalize_value(value, name=name, source=source)
    if got != declared_type:
        hint = ''
        if declared_type == DOUBLE and got == INTEGER:
            hint = f' (ROS 2 does not convert integers to doubles: write {value}.0)'
        elif declared_type == DOUBLE_ARRAY and got == INTEGER_ARRAY:
            hint = ' (ROS 2 does not convert integers to doubles: write every element with a .0)'
        declared = f' with default {default!r}' if default is not None else ''
        raise ParamError(
            f"parameter '{name}': {source} gives {value!r} of type {describe_type(got)}, "
            f'but it was declared{declared} as {describe_type(declared_type)}{hint}',
            name=name, source=source)
    return value


def resolve_scalar(text: str, *, quoted: bool = False, str_tag: bool = False):
    """Typed value of one YAML scalar by rcl_yaml_param_parser's rules (see module doc)."""
    if str_tag or quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    ival = _strtoll(text)
    if ival is not None:
        return ival
    dval = _strtod(text)
    if dval is not None:
        return dval
    return text


_INT_RE = re.compile(r'[ \t\n\v\f\r]*([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')


def _strtoll(text):
    """``strtoll(text, &end, 0)`` when it consumes all of ``text`` without overflow, else None."""
    m = _INT_RE.fullmatch(text)
    if not m or not text:
        return None
    sign, digits = m.groups()
    if digits.lower().startswith('0x'):
        val = int(digits, 16)
    elif len(digits) > 1 and digits.startswith('0'):
        val = int(digits, 8)
    else:
        val = int(digits)
    val = -val if sign == '-' else val
    if not _INT64_MIN <= val <= _INT64_MAX:
        return None  # strtoll sets ERANGE; rcl then tries strtod
    return val


_FLOAT_RE = re.compile(
    r'[ \t\n\v\f\r]*[+-]?('
    r'(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?'
    r'|0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?'
    r'|[iI][nN][fF](?:[iI][nN][iI][tT][yY])?'
    r'|[nN][aA][nN](?:\([0-9A-Za-z_]*\))?)')
_YAML_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan,
                 '.inf': math.inf, '.Inf': math.inf, '.INF': math.inf,
                 '+.inf': math.inf, '+.Inf': math.inf, '+.INF': math.inf,
                 '-.inf': -math.inf, '-.Inf': -math.inf, '-.INF': -math.inf}


def _strtod(text):
    """``strtod`` consuming all of ``text`` (plus rcl's ``.inf``/``.nan`` forms), else None."""
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    if not text or not _FLOAT_RE.fullmatch(text):
        return None
    body = text.strip()
    if body.lstrip('+-').lower().startswith('0x'):
        neg = body.startswith('-')
        val = float.fromhex(body.lstrip('+-'))
        val = -val if neg else val
    elif 'nan' in body.lower():
        val = math.nan
    else:
        val = float(body)
    if math.isinf(val) and 'inf' not in body.lower():
        return None  # overflow: strtod sets ERANGE, rcl makes it a string
    return val


# ------------------------------------------------------------------------- YAML events


@dataclass
class _Scalar:
    value: str
    quoted: bool
    str_tag: bool
    line: int


@dataclass
class _Seq:
    items: list
    line: int


@dataclass
class _Map:
    items: list  # [(key _Scalar, value node)]
    line: int


def _compose(events, source):
    """Tree of _Map/_Seq/_Scalar from a PyYAML event stream (aliases refused, like rcl)."""

    def node(ev):
        line = ev.start_mark.line + 1 if ev.start_mark else 0
        if isinstance(ev, yaml.AliasEvent):
            raise ParamError(f'{source}:{line}: YAML aliases are not supported by ROS 2 '
                             'parameter files', source=source)
        if isinstance(ev, yaml.ScalarEvent):
            return _Scalar(ev.value, ev.style in ("'", '"'), ev.tag in ('!!str', _STR_TAG),
                           line)
        if isinstance(ev, yaml.SequenceStartEvent):
            items = []
            for sub in it:
                if isinstance(sub, yaml.SequenceEndEvent):
                    return _Seq(items, line)
                items.append(node(sub))
        if isinstance(ev, yaml.MappingStartEvent):
            items = []
            for sub in it:
                if isinstance(sub, yaml.MappingEndEvent):
                    return _Map(items, line)
                key = node(sub)
                if not isinstance(key, _Scalar):
                    raise ParamError(f'{source}:{key.line}: mapping keys must be plain names',
                                     source=source)
                items.append((key, node(next(it))))
        raise ParamError(f'{source}:{line}: unexpected YAML event {type(ev).__name__}',
                         source=source)  # pragma: no cover

    it = iter(events)
    docs = []
    try:
        for ev in it:
            if isinstance(ev, (yaml.StreamStartEvent, yaml.StreamEndEvent,
                               yaml.DocumentStartEvent, yaml.DocumentEndEvent)):
                continue
            docs.append(node(ev))
    except yaml.YAMLError as exc:
        raise ParamError(f'{source}: not valid YAML: {exc}', source=source) from None
    return docs


def _value(node, name, source):
    """Typed parameter value of a scalar or flow/block sequence node."""
    where = f"{source}:{node.line}: parameter '{name}'"
    if isinstance(node, _Scalar):
        if node.value == '' and not node.quoted and not node.str_tag:
            raise ParamError(f'{where} has no value', name=name, source=source)
        return resolve_scalar(node.value, quoted=node.quoted, str_tag=node.str_tag)
    if isinstance(node, _Seq):
        if not node.items:
            raise ParamError(
                f'{where} is an empty sequence, which has no type in ROS 2 (rcl leaves it '
                'PARAMETER_NOT_SET); give its elements or remove it', name=name, source=source)
        values = []
        first = None
        for item in node.items:
            if not isinstance(item, _Scalar):
                raise ParamError(f'{where}: sequences may only hold scalars (no nesting)',
                                 name=name, source=source)
            v = _value(item, name, source)
            t = type_of(v, name=name, source=source)
            if first is None:
                first = t
            elif t != first:
                raise ParamError(
                    f'{where}: a sequence must have elements of one type; '
                    f'{item.value!r} at line {item.line} is {describe_type(t)} but the first '
                    f'element is {describe_type(first)}', name=name, source=source)
            values.append(v)
        return values
    raise ParamError(f'{where} must be a scalar or a sequence', name=name,
                     source=source)  # pragma: no cover


# ---------------------------------------------------------------------- override table


@dataclass(frozen=True)
class Override:
    """One parameter value from a params file or ``-p`` rule."""

    value: Any
    type: str
    source: str


def node_pattern(name: str) -> str:
    """Node-name key as rclpy matches it: a leading ``/`` added."""
    return name if name.startswith('/') else '/' + name


def node_matches(pattern: str, fqn: str) -> bool:
    """Whether the params-file node key ``pattern`` selects node ``fqn`` (rclpy's regex)."""
    regex = node_pattern(pattern).replace('/*', r'(/\w+)')
    try:
        return re.fullmatch(regex, fqn) is not None
    except re.error:
        return False


@dataclass
class ParamOverrides:
    """The ``rcl_params_t`` of one argument list: node-name entries in first-seen order."""

    entries: Dict[str, Dict[str, Override]] = field(default_factory=dict)
    files: List[str] = field(default_factory=list)

    def _entry(self, node_name: str) -> Dict[str, Override]:
        return self.entries.setdefault(node_pattern(node_name), {})

    def set(self, node_name: str, name: str, value, source: str):
        value, t = normalize_value(value, name=name, source=source)
        self._entry(node_name)[name] = Override(value, t, source)

    def add_yaml(self, text: str, source: str = '<string>'):
        """Add the parameters of a params-file text (see module doc)."""
        try:
            events = list(yaml.parse(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)))
        except yaml.YAMLError as exc:
            raise ParamError(f'{source}: not valid YAML: {exc}', source=source) from None
        for doc in _compose(events, source):
            if isinstance(doc, _Scalar) and doc.value == '':
                continue
            if not isinstance(doc, _Map):
                raise ParamError(
                    f'{source}:{doc.line}: a params file must be a mapping of node names to '
                    f'{{{PARAMS_KEY}: ...}}', source=source)
            self._walk_nodes(doc, [], source)
        return self

    def add_file(self, path):
        """Add the parameters of the params file ``path``."""
        p = Path(path)
        try:
            text = p.read_text(encoding='utf-8')
        except OSError as exc:
            raise ParamError(f'cannot read params file {p}: {exc.strerror or exc}',
                             source=str(p)) from None
        self.files.append(str(p))
        return self.add_yaml(text, str(p))

    def _walk_nodes(self, mapping: _Map, ns: List[str], source: str):
        for key, val in mapping.items:
            where = f'{source}:{key.line}: key {key.value!r}'
            if key.value == '':
                raise ParamError(f'{source}:{key.line}: empty key', source=source)
            if key.value == PARAMS_KEY:
                if not ns:
                    raise ParamError(f'{where}: there is no node name above {PARAMS_KEY}',
                                     source=source)
                node_name = node_pattern('/'.join(ns))
                if '//' in node_name:
                    raise ParamError(f'{where}: node name {node_name!r} has repeated slashes',
                                     source=source)
                if not isinstance(val, _Map):
                    raise ParamError(f'{where} of node {node_name!r} must be a mapping of '
                                     'parameter names to values', source=source)
                entry = self.entries.setdefault(node_name, {})
                self._walk_params(val, '', entry, source)
            elif isinstance(val, _Map):
                self._walk_nodes(val, ns + [key.value.strip('/') if ns else key.value.rstrip('/')],
                                 source)
            else:
                path = '/'.join(ns + [key.value])
                raise ParamError(
                    f'{where}: unknown structure -- {path!r} is not a node name followed by '
                    f'{PARAMS_KEY}: (a value or sequence cannot come before {PARAMS_KEY})',
                    source=source)

    def _walk_params(self, mapping: _Map, prefix: str, entry: Dict[str, Override], source):
        for key, val in mapping.items:
            if key.value == '':
                raise ParamError(f'{source}:{key.line}: empty parameter name', source=source)
            name = prefix + key.value
            if isinstance(val, _Map):
                self._walk_params(val, name + '.', entry, source)
                continue
            value = _value(val, name, source)
            entry[name] = Override(value, type_of(value, name=name), f'{source}:{val.line}')

    def add_rule(self, rule: str):
        """Add one ``-p`` rule: ``name:=value`` or ``node:name:=value`` (value parsed as YAML)."""
        if ':=' not in rule:
            raise ParamError(f"-p rule {rule!r} must be 'name:=value' or 'node:name:=value'",
                             source=f'-p {rule}')
        lhs, text = rule.split(':=', 1)
        node_name, _, name = lhs.rpartition(':')
        node_name = node_name or '/**'
        source = f'-p {rule}'
        if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_.]*', name or ''):
            raise ParamError(f'{source}: invalid parameter name {name!r}', name=name or None,
                             source=source)
        if not re.fullmatch(r'/?[\w*]+(/[\w*]+)*', node_name):
            raise ParamError(f'{source}: invalid node name {node_name!r}', source=source)
        if not text.strip():
            raise ParamError(f"{source}: parameter '{name}' has no value", name=name,
                             source=source)
        try:
            docs = _compose(yaml.parse(text, Loader=yaml.SafeLoader), source)
        except yaml.YAMLError as exc:
            raise ParamError(f'{source}: not valid YAML: {exc}', source=source) from None
        if len(docs) != 1 or isinstance(docs[0], _Map):
            raise ParamError(f'{source}: the value must be one scalar or sequence',
                             name=name, source=source)
        value = _value(docs[0], name, source)
        self._entry(node_name)[name] = Override(value, type_of(value, name=name), source)
        return self

    def for_node(self, fqn: str) -> Dict[str, Override]:
        """The overrides of node ``fqn``: matching entries in first-seen order, later wins."""
        result: Dict[str, Override] = {}
        for pattern, params in self.entries.items():
            if node_matches(pattern, fqn):
                result.update(params)
        return result


def load_params_file(path) -> ParamOverrides:
    """:class:`ParamOverrides` of one params file."""
    return ParamOverrides().add_file(path)


def params_for_node(path, fqn: str) -> Dict[str, Any]:
    """``{name: value}`` that the params file ``path`` gives node ``fqn``."""
    return {k: o.value for k, o in load_params_file(path).for_node(fqn).items()}


# ------------------------------------------------------------------------- --ros-args

_FLAGS_WITH_VALUE = {'--log-level', '--log-config-file', '--log-file-name', '-e', '--enclave'}
_FLAGS_ALONE = {'--enable-rosout-logs', '--disable-rosout-logs', '--enable-stdout-logs',
                '--disable-stdout-logs', '--enable-external-lib-logs',
                '--disable-external-lib-logs'}


@dataclass
class RosArgs:
    """What ``--ros-args`` sections of an argument list say (as rcl parses them)."""

    params: ParamOverrides = field(default_factory=ParamOverrides)
    remaps: List[Tuple[Optional[str], str, str]] = field(default_factory=list)  # (node, from, to)
    log_level: Optional[str] = None
    user_args: List[str] = field(default_factory=list)


def parse_ros_args(argv) -> RosArgs:
    """Parse ``argv``: ``--ros-args`` ... [``--``] sections; the rest are user arguments.

    Inside a ROS section: ``-p/--param RULE``, ``--params-file FILE``, ``-r/--remap RULE``,
    ``--log-level L``, ``-e/--enclave E``, the log-config/log-file flags and the rosout/
    stdout/external-lib log switches.  Anything else there is an error, as rclpy's
    ``UnknownROSArgsError``.
    """
    out = RosArgs()
    argv = [] if argv is None else list(argv)
    in_ros = False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            in_ros = True
        elif not in_ros:
            out.user_args.append(a)
        elif a == '--':
            in_ros = False
        elif a in ('-p', '--param', '--params-file', '-r', '--remap') or a in _FLAGS_WITH_VALUE:
            if i + 1 >= len(argv):
                raise ParamError(f'--ros-args: {a} needs a value', source=a)
            v = argv[i + 1]
            i += 1
            if a in ('-p', '--param'):
                out.params.add_rule(v)
            elif a == '--params-file':
                out.params.add_file(v)
            elif a in ('-r', '--remap'):
                out.remaps.append(_parse_remap(v))
            elif a == '--log-level':
                out.log_level = v
        elif a in _FLAGS_ALONE:
            pass
        else:
            raise RosRuntimeError(f'unknown ROS argument {a!r} after --ros-args')
        i += 1
    return out


def _parse_remap(rule: str):
    if ':=' not in rule:
        raise RosRuntimeError(f"remap rule {rule!r} must be 'from:=to' or 'node:from:=to'")
    lhs, to = rule.split(':=', 1)
    node = None
    if ':' in lhs:
        node, lhs = lhs.split(':', 1)
    if not lhs or not to:
        raise RosRuntimeError(f'remap rule {rule!r} has an empty side')
    return node, lhs, to


__all__ = [
    'PARAMS_KEY', 'BOOL', 'INTEGER', 'DOUBLE', 'STRING', 'BOOL_ARRAY', 'INTEGER_ARRAY',
    'DOUBLE_ARRAY', 'STRING_ARRAY', 'ParamError', 'Override', 'ParamOverrides', 'RosArgs',
    'describe_type', 'type_of', 'normalize_value', 'check_override', 'resolve_scalar',
    'node_matches', 'load_params_file', 'params_for_node', 'parse_ros_args',
]
