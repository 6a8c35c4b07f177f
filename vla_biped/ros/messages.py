"""ROS 2 messages on both runtimes, named by their full type name.

Node code builds messages with :func:`make` and never imports a message package itself::

    msg = make('sensor_msgs/msg/JointState', header={'stamp': time_msg(t_ns)},
               name=['hip'], position=[0.1])

* **embedded** runtime: the result is an instance of the ``rosbags`` typestore dataclass of
  ROS 2 Jazzy (``Stores.ROS2_JAZZY``).  Those dataclasses have no defaults, so :func:`make`
  fills every field that is not given with its ROS 2 default (0, 0.0, False, '', nested
  default messages, empty sequences, zero-filled fixed arrays).  Primitive arrays and
  sequences become ``numpy`` arrays of the field's dtype (what the typestore's CDR
  serializer needs); string and message sequences are lists.  Nested messages may be given
  as dicts of their fields.
* **rclpy** runtime: the real message class, imported from its generated package
  (``sensor_msgs.msg.JointState``), its fields set by attribute (nested messages may be given
  as dicts, sequences of messages as lists of instances or dicts).  ``rosidl_runtime_py`` is
  not used: it has no PyPI wheel.  A message package that is not installed (``tf2_msgs`` on
  the PyPI wheels) is a :class:`MessageError` naming it (:func:`rclpy_available` asks
  without raising).

A type name is ``pkg/msg/Type``; the short form ``pkg/Type`` is accepted and normalized.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from vla_biped.ros import MessageError

_DTYPES = {
    'bool': np.bool_,
    'byte': np.uint8,
    'char': np.uint8,
    'octet': np.uint8,
    'uint8': np.uint8,
    'int8': np.int8,
    'int16': np.int16,
    'uint16': np.uint16,
    'int32': np.int32,
    'uint32': np.uint32,
    'int64': np.int64,
    'uint64': np.uint64,
    'float32': np.float32,
    'float64': np.float64,
}
_STRINGS = ('string', 'wstring')


@functools.lru_cache(maxsize=1)
def typestore():
    """The ``rosbags`` typestore of ROS 2 Jazzy (created once)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def normalize_type_name(type_name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``; a :class:`MessageError` otherwise."""
    if not isinstance(type_name, str):
        raise MessageError(f'message type name must be a str, got {type_name!r}')
    parts = type_name.strip('/').split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise MessageError(
            f"message type name must look like 'pkg/msg/Type', got {type_name!r}")
    return '/'.join(parts)


def is_known(type_name: str) -> bool:
    """Whether the embedded typestore knows ``type_name``."""
    try:
        return normalize_type_name(type_name) in typestore().fielddefs
    except MessageError:
        return False


def _fielddefs(type_name: str):
    try:
        return typestore().fielddefs[type_name][1]
    except KeyError:
        raise MessageError(
            f"unknown message type {type_name!r} (not in the rosbags ROS2_JAZZY typestore)"
        ) from None


def message_class(type_name: str, runtime: str = 'embedded'):
    """The class of ``type_name`` on ``runtime`` ('embedded' or 'rclpy')."""
    type_name = normalize_type_name(type_name)
    if runtime == 'rclpy':
        return _rclpy_class(type_name)
    _fielddefs(type_name)
    return typestore().types[type_name]


@functools.lru_cache(maxsize=None)
def _rclpy_class(type_name: str):
    import importlib

    pkg, _, name = type_name.split('/')
    try:
        module = importlib.import_module(f'{pkg}.msg')
    except ModuleNotFoundError as exc:
        raise MessageError(f'message type {type_name!r}: the message package {pkg!r} is not '
                           f'installed ({exc})') from None
    cls = getattr(module, name, None)
    if cls is None:
        raise MessageError(f'message type {type_name!r}: package {pkg!r} has no message '
                           f'{name!r}')
    return cls


def rclpy_available(type_name: str) -> bool:
    """Whether the rclpy message class of ``type_name`` can be imported here."""
    try:
        _rclpy_class(normalize_type_name(type_name))
        return True
    except MessageError:
        return False


def type_name_of(msg) -> str:
    """Full type name of a message instance of either runtime."""
    name = getattr(msg, '__msgtype__', None)
    if isinstance(name, str):
        return name
    cls = type(msg)
    module = cls.__module__.split('.')  # rclpy: sensor_msgs.msg._joint_state
    if len(module) >= 2 and module[1] == 'msg':
        return f'{module[0]}/msg/{cls.__name__}'
    raise MessageError(f'{msg!r} is not a ROS 2 message')


# ----------------------------------------------------------------------------- embedded


def _default(desc):
    kind, spec = desc
    kind = getattr(kind, 'name', kind)
    if kind == 'BASE':
        base = spec[0]
        if base in _STRINGS:
            return ''
        if base == 'bool':
            return False
        if base.startswith('float'):
            return 0.0
        return 0
    if kind == 'NAME':
        return _build(spec, {})
    if kind == 'ARRAY':
        inner, size = spec
        ikind = getattr(inner[0], 'name', inner[0])
        if ikind == 'BASE' and inner[1][0] in _DTYPES:
            return np.zeros(size, dtype=_DTYPES[inner[1][0]])
        return [_default(inner) for _ in range(size)]
    if kind == 'SEQUENCE':
        inner = spec[0]
        ikind = getattr(inner[0], 'name', inner[0])
        if ikind == 'BASE' and inner[1][0] in _DTYPES:
            return np.zeros(0, dtype=_DTYPES[inner[1][0]])
        return []
    raise MessageError(f'unsupported field description {desc!r}')  # pragma: no cover


def _convert(desc, value, where):
    kind, spec = desc
    kind = getattr(kind, 'name', kind)
    if kind == 'BASE':
        base = spec[0]
        try:
            if base in _STRINGS:
                if not isinstance(value, str):
                    raise TypeError('not a str')
                return value
            if base == 'bool':
                return bool(value)
            if base.startswith('float'):
                return float(value)
            if isinstance(value, (float, np.floating)) and not float(value).is_integer():
                raise TypeError('not an integer')
            return int(value)
        except (TypeError, ValueError) as exc:
            raise MessageError(f'{where}: {value!r} does not fit a {base} field ({exc})') from None
    if kind == 'NAME':
        if isinstance(value, dict):
            return _build(spec, value, where)
        if getattr(value, '__msgtype__', None) != spec:
            raise MessageError(f'{where}: expected a {spec} message or a dict, got {value!r}')
        return value
    if kind in ('ARRAY', 'SEQUENCE'):
        inner = spec[0]
        ikind = getattr(inner[0], 'name', inner[0])
        if ikind == 'BASE' and inner[1][0] in _DTYPES:
            dtype = _DTYPES[inner[1][0]]
            if isinstance(value, (bytes, bytearray, memoryview)):
                arr = np.frombuffer(bytes(value), dtype=dtype).copy()
            else:
                try:
                    arr = np.asarray(value)
                    if arr.ndim != 1 and arr.size == 0:
                        arr = arr.reshape(0)
                    if arr.ndim != 1:
                        raise ValueError(f'expected a 1-d sequence, got shape {arr.shape}')
                    if np.issubdtype(dtype, np.integer) and arr.size and not (
                            np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_):
                        if not np.all(np.equal(np.mod(arr.astype(float), 1), 0)):
                            raise ValueError('non-integer value in an integer array')
                    arr = arr.astype(dtype, copy=True)
                except (TypeError, ValueError) as exc:
                    raise MessageError(
                        f'{where}: {value!r} does not fit a {inner[1][0]}[] field ({exc})'
                    ) from None
        else:
            if isinstance(value, (str, bytes, dict)):
                raise MessageError(f'{where}: expected a sequence, got {value!r}')
            arr = [_convert(inner, v, f'{where}[{i}]') for i, v in enumerate(value)]
        if kind == 'ARRAY' and len(arr) != spec[1]:
            raise MessageError(f'{where}: fixed array needs {spec[1]} elements, got {len(arr)}')
        if kind == 'SEQUENCE' and spec[1] and len(arr) > spec[1]:
            raise MessageError(f'{where}: bounded sequence takes at most {spec[1]} elements')
        return arr
    raise MessageError(f'unsupported field description {desc!r}')  # pragma: no cover


def _build(type_name, fields, where=None):
    where = where or type_name
    defs = _fielddefs(type_name)
    names = {name for name, _ in defs}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise MessageError(
            f'{where}: unknown field(s) {unknown}; {type_name} has {[n for n, _ in defs]}')
    kwargs = {}
    for name, desc in defs:
        if name in fields:
            kwargs[name] = _convert(desc, fields[name], f'{where}.{name}')
        else:
            kwargs[name] = _default(desc)
    return typestore().types[type_name](**kwargs)


def make(type_name: str, runtime: str = 'embedded', **fields: Any):
    """A ``type_name`` message of ``runtime``: ``fields`` set, every other field at its default."""
    type_name = normalize_type_name(type_name)
    if runtime == 'rclpy':
        msg = message_class(type_name, 'rclpy')()
        try:
            _set_rclpy_fields(msg, fields)
        except (AttributeError, TypeError, ValueError, AssertionError) as exc:
            raise MessageError(f'{type_name}: {exc}') from exc
        return msg
    if runtime != 'embedded':
        raise MessageError(f"runtime must be 'embedded' or 'rclpy', got {runtime!r}")
    return _build(type_name, fields)


def _is_rclpy_msg(value) -> bool:
    return hasattr(type(value), 'get_fields_and_field_types')


def _set_rclpy_fields(msg, fields):
    """Set ``fields`` on an rclpy message: nested dicts recursively, message instances as
    they are; the generated setters check types and bounds (AssertionError/TypeError)."""
    slots = msg.get_fields_and_field_types()
    for name, value in fields.items():
        if name not in slots:
            raise AttributeError(f'unknown field {name!r}; {type(msg).__name__} has '
                                 f'{list(slots)}')
        if isinstance(value, dict):
            _set_rclpy_fields(getattr(msg, name), value)
            continue
        if isinstance(value, (list, tuple)) and value and isinstance(value[0], dict):
            inner = slots[name]
            inner = inner[len('sequence<'):-1] if inner.startswith('sequence<') else inner
            inner = inner.split(',')[0].rstrip('>').strip()
            cls = _rclpy_class(normalize_type_name(inner))
            items = []
            for v in value:
                m = cls()
                _set_rclpy_fields(m, v)
                items.append(m)
            value = items
        elif isinstance(value, np.ndarray) and value.dtype != object:
            value = value.tolist() if slots[name].startswith('sequence<string') else value
        setattr(msg, name, value)


# ------------------------------------------------------------------------------- time


def time_msg(ns: int, runtime: str = 'embedded'):
    """``builtin_interfaces/msg/Time`` of ``ns`` nanoseconds (``ns`` >= 0)."""
    ns = int(ns)
    if ns < 0:
        raise MessageError(f'a ROS time cannot be negative: {ns} ns')
    return make('builtin_interfaces/msg/Time', runtime, sec=ns // 1_000_000_000,
                nanosec=ns % 1_000_000_000)


def time_ns(stamp) -> int:
    """Nanoseconds of a ``builtin_interfaces/msg/Time`` (either runtime)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


__all__ = ['typestore', 'normalize_type_name', 'is_known', 'message_class', 'rclpy_available',
           'type_name_of',
           'make', 'time_msg', 'time_ns']
