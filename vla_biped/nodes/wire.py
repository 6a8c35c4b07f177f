"""Messages of the node graph on the wire: fast builders for both runtimes and fast CDR.

The nodes publish up to ten messages per sampling period (5 kHz), so the generic
:func:`vla_biped.ros.messages.make` (which fills defaults and converts every field, ~20 us
for a JointState) and the typestore's generic ``serialize_cdr`` (~15 us) would dominate a
run.  This module gives

* :class:`Wire`: builders of the handful of message types the nodes use.  Embedded
  runtime: the ``rosbags`` Jazzy typestore dataclasses built directly (every field given,
  float arrays as float64 ``numpy`` arrays -- what ``make`` would produce); rclpy: the
  generated message classes built with keyword arguments (float sequences as
  ``array('d')``, which their setters take without a per-element check);
* :data:`SERIALIZERS`: CDR (little endian, XCDR1, as rosbag2 stores it) of those types,
  byte-identical to ``typestore().serialize_cdr`` (checked in the tests, also on random
  messages: ``test/test_cdr_fast.py``), used by the recorder node; any other type falls
  back to the typestore.  What does not change between messages (frame ids, joint names,
  layouts, alignment padding) is encoded once and cached.

Embedded messages are shared by reference and never mutated once built (as ROS 2
intra-process), so the builders share what repeats: one ``Time`` per instant, one
``Header`` per (instant, frame), one ``MultiArrayLayout`` per distinct ``dims`` (which the
serializer recognises and does not encode again), one read-only empty ``effort`` array; and
they build the dataclasses positionally (the field order is checked once).
"""

from __future__ import annotations

import array
import struct
from typing import Callable, Dict, Iterable, List, Sequence

import numpy as np

from vla_biped.ros import messages as M
from vla_biped.ros.cdr import CdrError, align, frame_id, js_layout
from vla_biped.ros.runtime import EMBEDDED, RCLPY

_ENC = b'\x00\x01\x00\x00'
_P_TIME = struct.Struct('<iI').pack
_P_U32 = struct.Struct('<I').pack
_P_3D = struct.Struct('<3d').pack
_P_6D = struct.Struct('<6d').pack
_P_7D = struct.Struct('<7d').pack
_ZEROS = b'\x00' * 8


def _split_ns(ns: int):
    ns = int(ns)
    return ns // 1_000_000_000, ns % 1_000_000_000


_F8 = np.dtype('<f8')
_EMPTY_F64 = np.zeros(0)
_EMPTY_F64.flags.writeable = False


def _f64(a) -> np.ndarray:
    # taken by reference when already a float64 array: callers pass fresh arrays and never
    # mutate them afterwards (messages are shared by reference, as ROS 2 intra-process)
    if a.__class__ is np.ndarray and a.dtype is _F8:
        return a
    if a.__class__ is tuple and not a:
        return _EMPTY_F64
    return np.asarray(a, dtype=np.float64)


#: the dataclass fields, in order, that the builders pass positionally
_POSITIONAL = {
    'builtin_interfaces/msg/Time': ('sec', 'nanosec'),
    'std_msgs/msg/Header': ('stamp', 'frame_id'),
    'sensor_msgs/msg/JointState': ('header', 'name', 'position', 'velocity', 'effort'),
    'geometry_msgs/msg/Point': ('x', 'y', 'z'),
    'geometry_msgs/msg/Quaternion': ('x', 'y', 'z', 'w'),
    'geometry_msgs/msg/Vector3': ('x', 'y', 'z'),
    'geometry_msgs/msg/Pose': ('position', 'orientation'),
    'geometry_msgs/msg/PoseStamped': ('header', 'pose'),
    'geometry_msgs/msg/PoseWithCovariance': ('pose', 'covariance'),
    'geometry_msgs/msg/PoseWithCovarianceStamped': ('header', 'pose'),
    'geometry_msgs/msg/Wrench': ('force', 'torque'),
    'geometry_msgs/msg/WrenchStamped': ('header', 'wrench'),
    'geometry_msgs/msg/PointStamped': ('header', 'point'),
    'rosgraph_msgs/msg/Clock': ('clock',),
    'std_msgs/msg/Float64MultiArray': ('layout', 'data'),
}


def _positional_ok(types) -> bool:
    import dataclasses

    for name, order in _POSITIONAL.items():
        fields = [f.name for f in dataclasses.fields(types[name])]
        if tuple(fields[:len(order)]) != order:
            return False
    return True


# ---------------------------------------------------------------------------- builders


class Wire:
    """Message builders of one runtime (``'embedded'`` or ``'rclpy'``)."""

    has_tf = True

    def __init__(self, runtime: str = EMBEDDED):
        if runtime not in (EMBEDDED, RCLPY):
            raise ValueError(f'unknown runtime {runtime!r}')
        self.runtime = runtime
        self._hcache = {}
        self._lcache = {}
        if runtime == EMBEDDED:
            t = M.typestore().types
            self._Time = t['builtin_interfaces/msg/Time']
            self._Header = t['std_msgs/msg/Header']
            self._JointState = t['sensor_msgs/msg/JointState']
            self._Point = t['geometry_msgs/msg/Point']
            self._Quat = t['geometry_msgs/msg/Quaternion']
            self._Vec = t['geometry_msgs/msg/Vector3']
            self._Pose = t['geometry_msgs/msg/Pose']
            self._PoseStamped = t['geometry_msgs/msg/PoseStamped']
            self._PoseCov = t['geometry_msgs/msg/PoseWithCovariance']
            self._PoseCovStamped = t['geometry_msgs/msg/PoseWithCovarianceStamped']
            self._Wrench = t['geometry_msgs/msg/Wrench']
            self._WrenchStamped = t['geometry_msgs/msg/WrenchStamped']
            self._PointStamped = t['geometry_msgs/msg/PointStamped']
            self._Clock = t['rosgraph_msgs/msg/Clock']
            self._String = t['std_msgs/msg/String']
            self._F64MA = t['std_msgs/msg/Float64MultiArray']
            self._Layout = t['std_msgs/msg/MultiArrayLayout']
            self._Dim = t['std_msgs/msg/MultiArrayDimension']
            self._TF = t['tf2_msgs/msg/TFMessage']
            self._TS = t['geometry_msgs/msg/TransformStamped']
            self._Transform = t['geometry_msgs/msg/Transform']
            self._Diag = t['diagnostic_msgs/msg/DiagnosticStatus']
            self._KV = t['diagnostic_msgs/msg/KeyValue']
            if not _positional_ok(t):   # pragma: no cover - another rosbags' field order
                raise RuntimeError('the typestore dataclasses do not have the field order '
                                   'that vla_biped.nodes.wire builds them with')
        else:
            # the generated classes, built with keyword arguments (no generic field setter:
            # every publish of the 5 kHz loop goes through here)
            c = M.message_class
            self._Time = c('builtin_interfaces/msg/Time', RCLPY)
            self._Header = c('std_msgs/msg/Header', RCLPY)
            self._JointState = c('sensor_msgs/msg/JointState', RCLPY)
            self._Point = c('geometry_msgs/msg/Point', RCLPY)
            self._Quat = c('geometry_msgs/msg/Quaternion', RCLPY)
            self._Vec = c('geometry_msgs/msg/Vector3', RCLPY)
            self._Pose = c('geometry_msgs/msg/Pose', RCLPY)
            self._PoseStamped = c('geometry_msgs/msg/PoseStamped', RCLPY)
            self._PoseCov = c('geometry_msgs/msg/PoseWithCovariance', RCLPY)
            self._PoseCovStamped = c('geometry_msgs/msg/PoseWithCovarianceStamped', RCLPY)
            self._Wrench = c('geometry_msgs/msg/Wrench', RCLPY)
            self._WrenchStamped = c('geometry_msgs/msg/WrenchStamped', RCLPY)
            self._PointStamped = c('geometry_msgs/msg/PointStamped', RCLPY)
            self._Clock = c('rosgraph_msgs/msg/Clock', RCLPY)
            self._String = c('std_msgs/msg/String', RCLPY)
            self._F64MA = c('std_msgs/msg/Float64MultiArray', RCLPY)
            self._Layout = c('std_msgs/msg/MultiArrayLayout', RCLPY)
            self._Dim = c('std_msgs/msg/MultiArrayDimension', RCLPY)
            self._TS = c('geometry_msgs/msg/TransformStamped', RCLPY)
            self._Transform = c('geometry_msgs/msg/Transform', RCLPY)
            self._Diag = c('diagnostic_msgs/msg/DiagnosticStatus', RCLPY)
            self._KV = c('diagnostic_msgs/msg/KeyValue', RCLPY)
            # tf2_msgs has no PyPI wheel: without it the nodes do not publish /tf (the
            # recorder derives it, see recorder_node)
            self.has_tf = M.rclpy_available('tf2_msgs/msg/TFMessage')
            self._TF = c('tf2_msgs/msg/TFMessage', RCLPY) if self.has_tf else None

    # -- helpers -----------------------------------------------------------------------
    def time(self, ns: int):
        if self.runtime == EMBEDDED:
            # shared like the headers: the messages of one instant carry one Time object
            if ns == self._time_ns:
                return self._time_obj
            obj = self._Time(*divmod(int(ns), 1_000_000_000))
            self._time_ns, self._time_obj = ns, obj
            return obj
        sec, nsec = _split_ns(ns)
        return self._Time(sec=sec, nanosec=nsec)

    _time_ns = None
    _time_obj = None

    def _layout(self, dims):
        """The MultiArrayLayout of ``dims``, one shared object per distinct ``dims``
        (registered with the serializer, which then skips encoding it)."""
        try:
            key = tuple(map(tuple, dims))
            hit = self._lcache.get(key)
        except TypeError:   # unhashable labels: build one each time
            key, hit = None, None
        if hit is not None:
            return hit
        layout = self._Layout(dim=[self._Dim(label=lab, size=int(s), stride=int(st))
                                   for lab, s, st in dims], data_offset=0)
        if key is not None:
            if len(self._lcache) > _CACHE_MAX:
                self._lcache.clear()
            self._lcache[key] = layout
            if len(_MA_WIRE) > _CACHE_MAX:
                _MA_WIRE.clear()
            _MA_WIRE[id(layout)] = (layout,) + _ma_layout(layout)
        return layout

    def header(self, ns: int, frame_id: str):
        if self.runtime == EMBEDDED:
            # messages are never mutated once built: one header per (stamp, frame) is shared
            hit = self._hcache.get(frame_id)
            if hit is not None and hit[0] == ns:
                return hit[1]
            h = self._Header(self.time(ns), frame_id)
            self._hcache[frame_id] = (ns, h)
            return h
        return self._Header(stamp=self.time(ns), frame_id=frame_id)

    # -- messages ----------------------------------------------------------------------
    def clock(self, ns: int):
        if self.runtime == EMBEDDED:
            return self._Clock(self.time(ns))
        return self._Clock(clock=self.time(ns))

    def string(self, text: str):
        if self.runtime == EMBEDDED:
            return self._String(data=text)
        return self._String(data=text)

    def joint_state(self, ns: int, frame_id: str, names: Sequence[str], position, velocity,
                    effort=()):
        """``names`` and the arrays are taken by reference: do not mutate them afterwards."""
        if self.runtime == EMBEDDED:
            return self._JointState(self.header(ns, frame_id), names, _f64(position),
                                    _f64(velocity), _f64(effort))
        return self._JointState(header=self.header(ns, frame_id), name=list(names),
                                position=_darray(position), velocity=_darray(velocity),
                                effort=_darray(effort))

    def pose_stamped(self, ns: int, frame_id: str, p, q):
        if self.runtime == EMBEDDED:
            pose = self._Pose(self._Point(float(p[0]), float(p[1]), float(p[2])),
                              self._Quat(float(q[0]), float(q[1]), float(q[2]), float(q[3])))
            return self._PoseStamped(self.header(ns, frame_id), pose)
        return self._PoseStamped(header=self.header(ns, frame_id), pose=self._rpose(p, q))

    def pose_cov_stamped(self, ns: int, frame_id: str, p, q, covariance=None):
        cov = np.zeros(36) if covariance is None else _f64(covariance).reshape(36)
        if self.runtime == EMBEDDED:
            pose = self._Pose(self._Point(float(p[0]), float(p[1]), float(p[2])),
                              self._Quat(float(q[0]), float(q[1]), float(q[2]), float(q[3])))
            return self._PoseCovStamped(self.header(ns, frame_id), self._PoseCov(pose, cov))
        return self._PoseCovStamped(header=self.header(ns, frame_id),
                                    pose=self._PoseCov(pose=self._rpose(p, q),
                                                       covariance=np.array(cov)))

    def wrench_stamped(self, ns: int, frame_id: str, force, torque=(0.0, 0.0, 0.0)):
        if self.runtime == EMBEDDED:
            w = self._Wrench(self._Vec(float(force[0]), float(force[1]), float(force[2])),
                             self._Vec(float(torque[0]), float(torque[1]), float(torque[2])))
            return self._WrenchStamped(self.header(ns, frame_id), w)
        return self._WrenchStamped(header=self.header(ns, frame_id),
                                   wrench=self._Wrench(force=self._vec(force),
                                                       torque=self._vec(torque)))

    def point_stamped(self, ns: int, frame_id: str, p):
        if self.runtime == EMBEDDED:
            return self._PointStamped(self.header(ns, frame_id),
                                      self._Point(float(p[0]), float(p[1]), float(p[2])))
        return self._PointStamped(header=self.header(ns, frame_id),
                                  point=self._Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))

    def float64_array(self, data, dims: Sequence[tuple]):
        """``dims``: (label, size, stride) of each dimension."""
        if self.runtime == EMBEDDED:
            return self._F64MA(self._layout(dims), _f64(data))
        key = tuple(map(tuple, dims))
        layout = self._lcache.get(key)
        if layout is None:
            layout = self._lcache[key] = self._Layout(
                dim=[self._Dim(label=lab, size=int(s), stride=int(st)) for lab, s, st in dims],
                data_offset=0)
        return self._F64MA(layout=layout, data=_darray(data))

    def tf(self, transforms: Iterable[tuple]):
        """``transforms``: (stamp_ns, parent, child, translation (3), quaternion xyzw)."""
        if self.runtime == EMBEDDED:
            out = []
            for ns, parent, child, t, q in transforms:
                tr = self._Transform(
                    translation=self._Vec(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                    rotation=self._Quat(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                        w=float(q[3])))
                out.append(self._TS(header=self.header(ns, parent), child_frame_id=child,
                                    transform=tr))
            return self._TF(transforms=out)
        if self._TF is None:
            raise M.MessageError("message type 'tf2_msgs/msg/TFMessage': the message package "
                                 "'tf2_msgs' is not installed")
        items = [self._TS(header=self.header(ns, parent), child_frame_id=child,
                          transform=self._Transform(translation=self._vec(t),
                                                    rotation=self._quat(q)))
                 for ns, parent, child, t, q in transforms]
        return self._TF(transforms=items)

    def diagnostic(self, level: int, name: str, message: str, hardware_id: str,
                   values: Dict[str, str]):
        if self.runtime == EMBEDDED:
            return self._Diag(level=int(level), name=name, message=message,
                              hardware_id=hardware_id,
                              values=[self._KV(key=k, value=str(v)) for k, v in values.items()])
        return self._Diag(level=bytes([int(level)]), name=name, message=message,
                          hardware_id=hardware_id,
                          values=[self._KV(key=k, value=str(v)) for k, v in values.items()])

    # -- rclpy parts -------------------------------------------------------------------
    def _vec(self, v):
        return self._Vec(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _quat(self, q):
        return self._Quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def _rpose(self, p, q):
        return self._Pose(position=self._Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                          orientation=self._quat(q))


def _darray(a) -> array.array:
    # array('d') is what the generated sequence<double> setter takes without a per-element
    # check
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return out


# ------------------------------------------------------------------------------- CDR
#
# CDR positions are counted from the end of the 4-byte encapsulation header (_ENC).  What
# does not change from message to message -- the header's frame_id, the joint names, a
# multi-array layout, and every alignment padding, which follows from those and the array
# lengths -- is encoded once and cached (bounded caches: cleared past _CACHE_MAX entries);
# a message then costs its stamp, its numbers and one ``b''.join``.

_CACHE_MAX = 512


def _string(text: str, pos: int):
    """CDR of a string at ``pos`` (aligned to 4 first): (bytes, new pos)."""
    pad = (-pos) & 3
    raw = text.encode('utf-8')
    return _ZEROS[:pad] + _P_U32(len(raw) + 1) + raw + b'\x00', pos + pad + 4 + len(raw) + 1


def _f64_bytes(a) -> bytes:
    """Little-endian float64 bytes of a 1-d array (a float64 ndarray as it is)."""
    if a.__class__ is np.ndarray and a.dtype is _F8:
        return a.tobytes()
    return np.ascontiguousarray(a, dtype='<f8').tobytes()


def _seq_head(n: int, pos: int):
    """Padding and length of a float64 sequence of ``n`` at ``pos``: (bytes, pos of data)."""
    pad = (-pos) & 3
    head = _ZEROS[:pad] + _P_U32(n)
    pos += pad + 4
    if n:
        pad = (-pos) & 7
        head += _ZEROS[:pad]
        pos += pad
    return head, pos


_HDR_CACHE: Dict[str, tuple] = {}


def _frame_tail(frame: str):
    """The CDR of a header's frame_id (4-aligned after its stamp): (bytes, their length)."""
    hit = _HDR_CACHE.get(frame)
    if hit is None:
        if len(_HDR_CACHE) > _CACHE_MAX:
            _HDR_CACHE.clear()
        raw = frame.encode('utf-8')
        tail = _P_U32(len(raw) + 1) + raw + b'\x00'
        hit = _HDR_CACHE[frame] = (tail, len(tail))
    return hit


def _header(h, pos: int):
    """CDR of a std_msgs/Header starting at ``pos``: (bytes, new pos)."""
    pad = (-pos) & 3
    tail, n = _frame_tail(h.frame_id)
    st = h.stamp
    return _ZEROS[:pad] + _P_TIME(st.sec, st.nanosec) + tail, pos + pad + 8 + n


_STAMPED: Dict[str, bytes] = {}


def _stamped_prefix(frame: str) -> bytes:
    """The frame_id of a header at 0 and the padding to 8 that a float64 field after it
    needs (PoseStamped, WrenchStamped, ...)."""
    hit = _STAMPED.get(frame)
    if hit is None:
        if len(_STAMPED) > _CACHE_MAX:
            _STAMPED.clear()
        tail, n = _frame_tail(frame)
        hit = _STAMPED[frame] = tail + _ZEROS[:(-(8 + n)) & 7]
    return hit


_JS_LAYOUT: Dict[tuple, tuple] = {}


def _js_layout(frame, names, n_pos, n_vel, n_eff):
    tail, n = _frame_tail(frame)
    pos = 8 + n
    pad = (-pos) & 3
    parts = [tail, _ZEROS[:pad], _P_U32(len(names))]
    pos += pad + 4
    for name in names:
        b, pos = _string(name, pos)
        parts.append(b)
    out = []
    for k in (n_pos, n_vel, n_eff):
        head, pos = _seq_head(k, pos)
        parts.append(head)
        out.append(b''.join(parts))
        parts = []
        pos += 8 * k
    return tuple(out)


def _joint_state(sec: int, nanosec: int, frame_id: str, names: tuple, p, v, e) -> bytes:
    """CDR of a sensor_msgs/JointState from its fields (float64 arrays)."""
    key = (frame_id, names, len(p), len(v), len(e))
    lay = _JS_LAYOUT.get(key)
    if lay is None:
        if len(_JS_LAYOUT) > _CACHE_MAX:
            _JS_LAYOUT.clear()
        lay = _JS_LAYOUT[key] = _js_layout(*key)
    return b''.join((_ENC, _P_TIME(sec, nanosec), lay[0], _f64_bytes(p), lay[1],
                     _f64_bytes(v), lay[2], _f64_bytes(e)))


def ser_joint_state(m) -> bytes:
    h = m.header
    st = h.stamp
    return _joint_state(st.sec, st.nanosec, h.frame_id, tuple(m.name), m.position, m.velocity, m.effort)


def _pose_stamped(sec: int, nanosec: int, frame_id: str, px, py, pz, qx, qy, qz, qw) -> bytes:
    """CDR of a geometry_msgs/PoseStamped from its fields."""
    return b''.join((_ENC, _P_TIME(sec, nanosec), _stamped_prefix(frame_id),
                     _P_7D(px, py, pz, qx, qy, qz, qw)))


def ser_pose_stamped(m) -> bytes:
    h = m.header
    st = h.stamp
    pose = m.pose
    a, q = pose.position, pose.orientation
    return _pose_stamped(st.sec, st.nanosec, h.frame_id, a.x, a.y, a.z, q.x, q.y, q.z, q.w)


def ser_pose_cov_stamped(m) -> bytes:
    h = m.header
    st = h.stamp
    pc = m.pose
    a, q = pc.pose.position, pc.pose.orientation
    return b''.join((_ENC, _P_TIME(st.sec, st.nanosec), _stamped_prefix(h.frame_id),
                     _P_7D(a.x, a.y, a.z, q.x, q.y, q.z, q.w), _f64_bytes(pc.covariance)))


def _wrench_stamped(sec: int, nanosec: int, frame_id: str, fx, fy, fz, tx, ty, tz) -> bytes:
    """CDR of a geometry_msgs/WrenchStamped from its fields."""
    return b''.join((_ENC, _P_TIME(sec, nanosec), _stamped_prefix(frame_id),
                     _P_6D(fx, fy, fz, tx, ty, tz)))


def ser_wrench_stamped(m) -> bytes:
    st = m.header.stamp
    f, t = m.wrench.force, m.wrench.torque
    return _wrench_stamped(st.sec, st.nanosec, m.header.frame_id, f.x, f.y, f.z, t.x, t.y, t.z)


def ser_point_stamped(m) -> bytes:
    h = m.header
    st = h.stamp
    p = m.point
    return b''.join((_ENC, _P_TIME(st.sec, st.nanosec), _stamped_prefix(h.frame_id),
                     _P_3D(p.x, p.y, p.z)))


def ser_clock(m) -> bytes:
    c = m.clock
    return _ENC + _P_TIME(c.sec, c.nanosec)


def ser_string(m) -> bytes:
    return _ENC + _string(m.data, 0)[0]


_MA_LAYOUT: Dict[tuple, tuple] = {}
#: layouts built by Wire.float64_array (shared, never mutated): id -> (layout, bytes, pos)
_MA_WIRE: Dict[int, tuple] = {}


def _ma_layout(lay):
    return _ma_layout_key((tuple((d.label, d.size, d.stride) for d in lay.dim), lay.data_offset))


def _ma_layout_key(key):
    """(CDR of a MultiArrayLayout, position after it) for ``key`` = (((label, size,
    stride), ...), data_offset)."""
    hit = _MA_LAYOUT.get(key)
    if hit is None:
        if len(_MA_LAYOUT) > _CACHE_MAX:
            _MA_LAYOUT.clear()
        dims, data_offset = key
        parts = [_P_U32(len(dims))]
        p = 4
        for label, size, stride in dims:
            b, p = _string(label, p)
            pad = (-p) & 3
            parts.append(b + _ZEROS[:pad] + struct.pack('<II', int(size), int(stride)))
            p += pad + 8
        parts.append(_P_U32(data_offset))
        p += 4
        hit = _MA_LAYOUT[key] = (b''.join(parts), p)
    return hit


def ser_float64_multiarray(m) -> bytes:
    lay = m.layout
    hit = _MA_WIRE.get(id(lay))
    if hit is not None and hit[0] is lay:
        pre, pos = hit[1], hit[2]
    else:
        pre, pos = _ma_layout(lay)
    data = m.data
    head, _ = _seq_head(len(data), pos)
    return b''.join((_ENC, pre, head, _f64_bytes(data)))


def ser_tf_message(m) -> bytes:
    out = [_ENC, _P_U32(len(m.transforms))]
    pos = 4
    for ts in m.transforms:
        h, pos = _header(ts.header, pos)
        c, pos = _string(ts.child_frame_id, pos)
        pad = (-pos) & 7
        t, r = ts.transform.translation, ts.transform.rotation
        out += [h, c, _ZEROS[:pad], _P_7D(t.x, t.y, t.z, r.x, r.y, r.z, r.w)]
        pos += pad + 56
    return b''.join(out)


# ------------------------------------------------------------ rclpy: CDR in and out
#
# On rclpy the per-period messages of the lockstep (the state, the command, the clock) are
# published as CDR built here (``Publisher.publish`` takes bytes: ``publish_raw``) and taken
# as CDR (raw subscriptions) decoded here: no rclpy message object is built, converted to C
# and serialized, or deserialized into Python strings and arrays, on the critical path.  The
# bytes are what rclpy's Fast-CDR writes, except that the alignment padding is zeros (rclpy
# leaves it uninitialized); every CDR reader decodes the same message.


def joint_state_cdr(ns: int, frame_id: str, names: Sequence[str], position, velocity,
                    effort) -> bytes:
    """CDR of a sensor_msgs/JointState stamped ``ns`` (float64 arrays; ``names`` a tuple)."""
    ns = int(ns)
    return _joint_state(ns // 1_000_000_000, ns % 1_000_000_000, frame_id, tuple(names), position,
                        velocity, effort)


def float64_array_cdr(data, dims: Sequence[tuple]) -> bytes:
    """CDR of a std_msgs/Float64MultiArray with ``dims`` (label, size, stride), data
    offset 0."""
    key = (tuple(map(tuple, dims)), 0)
    pre, pos = _ma_layout_key(key)
    a = np.ascontiguousarray(data, dtype='<f8')
    head, _ = _seq_head(len(a), pos)
    return b''.join((_ENC, pre, head, a.tobytes()))


def pose_stamped_cdr(ns: int, frame_id: str, p, q) -> bytes:
    """CDR of a geometry_msgs/PoseStamped stamped ``ns``, position ``p`` (3,), orientation
    ``q`` (x, y, z, w) (``ser_pose_stamped`` of ``Wire.pose_stamped``'s message, byte for
    byte)."""
    sec, nanosec = _split_ns(ns)
    return _pose_stamped(sec, nanosec, frame_id, float(p[0]), float(p[1]), float(p[2]),
                         float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def wrench_stamped_cdr(ns: int, frame_id: str, force, torque=(0.0, 0.0, 0.0)) -> bytes:
    """CDR of a geometry_msgs/WrenchStamped stamped ``ns`` (``ser_wrench_stamped`` of
    ``Wire.wrench_stamped``'s message, byte for byte)."""
    ns = int(ns)
    return _wrench_stamped(ns // 1_000_000_000, ns % 1_000_000_000, frame_id, float(force[0]),
                           float(force[1]), float(force[2]), float(torque[0]), float(torque[1]),
                           float(torque[2]))


def clock_cdr(ns: int) -> bytes:
    ns = int(ns)
    return _ENC + _P_TIME(ns // 1_000_000_000, ns % 1_000_000_000)


_U32 = struct.Struct('<I').unpack_from
_I32U32 = struct.Struct('<iI').unpack_from


class _Stamp:
    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec, nanosec):
        self.sec, self.nanosec = sec, nanosec


class _Header:
    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp, frame_id):
        self.stamp, self.frame_id = stamp, frame_id


class JointStateView:
    """A JointState decoded from CDR (:func:`decode_joint_state`), with the fields of the
    message the nodes read: ``header.stamp.sec/.nanosec``, ``header.frame_id``, ``name``,
    ``position``, ``velocity``, ``effort`` (read-only float64 arrays over the bytes)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')

    def __init__(self, header, name, position, velocity, effort):
        self.header, self.name = header, name
        self.position, self.velocity, self.effort = position, velocity, effort


class JointStateDecoder:
    """Decodes CDR JointStates; the layout (frame id, names, array counts) of the last one is
    kept, so a stream of the same layout costs a compare and three buffer views."""

    def __init__(self):
        self._key = None

    def __call__(self, data: bytes) -> JointStateView:
        k = self._key
        if k is None or len(data) != k[0] or data[12:k[1]] != k[2] \
                or data[k[3]:k[3] + 4] != k[4] or data[k[5]:k[5] + 4] != k[6]:
            names, arrays, _ = js_layout(data)
            frame, names = frame_id(data), tuple(names)
            (c0, _d0, _n0), (c1, _d1, _n1), (c2, _d2, _n2) = arrays
            # the bytes up to the position data (frame, names, count), and the other counts
            k = self._key = (len(data), arrays[0][1], bytes(data[12:arrays[0][1]]), c1,
                             bytes(data[c1:c1 + 4]), c2, bytes(data[c2:c2 + 4]), frame, names,
                             arrays)
        sec, nsec = _I32U32(data, 4)
        (_, d0, n0), (_, d1, n1), (_, d2, n2) = k[9]
        f = np.frombuffer
        return JointStateView(_Header(_Stamp(sec, nsec), k[7]), k[8],
                              f(data, '<f8', n0, d0), f(data, '<f8', n1, d1),
                              f(data, '<f8', n2, d2))


class Float64ArrayDecoder:
    """The ``data`` of CDR Float64MultiArrays (layout skipped; the last layout kept)."""

    def __init__(self):
        self._key = None

    def __call__(self, data: bytes) -> np.ndarray:
        k = self._key
        if k is None or len(data) != k[0] or data[4:k[1]] != k[2]:
            try:
                p = 4
                nd, = _U32(data, p)
                p += 4
                for _ in range(nd):
                    p = align(p, 4)
                    ln, = _U32(data, p)
                    p = align(p + 4 + ln, 4) + 8
                p = align(p, 4) + 4          # data_offset
                p = align(p, 4)
                n, = _U32(data, p)
                p += 4
                if n:
                    p = align(p, 8)
            except struct.error as exc:
                raise CdrError(f'not a Float64MultiArray: {exc}') from None
            if p + 8 * n > len(data):
                raise CdrError('a Float64MultiArray shorter than its data')
            k = self._key = (len(data), p, bytes(data[4:p]), n)
        return np.frombuffer(data, '<f8', k[3], k[1])


# ------------------------------------------------------------ rclpy: batches for the recorder
#
# On rclpy the plant's states and the controller's commands reach the recorder in batches
# (``vla_biped.nodes.topics.batch_topic``): a std_msgs/UInt8MultiArray (no dimensions, data
# offset 0) whose data is a run of entries, each the log time (int64 ns), the writer's wall
# time just after it published the message (int64 ns, the clock of DDS's source timestamps;
# 0 where unused) and the length (uint32) of its CDR, then those bytes -- the CDR the
# lockstep's reader got.

_P_ENTRY = struct.Struct('<qqI')
_BATCH_HEAD = _ENC + _P_U32(0) + _P_U32(0)      # encapsulation, no dims, data_offset 0


def batch_cdr(entries: Sequence[tuple]) -> bytes:
    """CDR of a batch of ``(log_time_ns, wall_ns, cdr)`` entries (a std_msgs/UInt8MultiArray)."""
    parts = []
    for t, w, cdr in entries:
        parts.append(_P_ENTRY.pack(t, w, len(cdr)))
        parts.append(cdr)
    body = b''.join(parts)
    return b''.join((_BATCH_HEAD, _P_U32(len(body)), body))


def batch_entries(data) -> List[tuple]:
    """The ``(log_time_ns, wall_ns, cdr)`` entries of a batch's CDR (:func:`batch_cdr`)."""
    mv = memoryview(data)
    if len(mv) < 16 or bytes(mv[:12]) != _BATCH_HEAD:
        raise CdrError(f'not a lockstep batch ({len(mv)} bytes)')
    n = _U32(mv, 12)[0]
    end = 16 + n
    if end > len(mv):
        raise CdrError(f'a lockstep batch shorter than its data ({len(mv)} < {end} bytes)')
    out, p, size = [], 16, _P_ENTRY.size
    while p < end:
        if p + size > end:
            raise CdrError('a lockstep batch entry cut short')
        t, w, k = _P_ENTRY.unpack_from(mv, p)
        p += size
        if p + k > end:
            raise CdrError('a lockstep batch entry cut short')
        out.append((t, w, bytes(mv[p:p + k])))
        p += k
    return out


class BatchWriter:
    """What one writer of a batched topic (``topics.BATCHED_TOPICS``: the plant's state and
    contact forces, the controller's command) also sends the recorder: its messages' CDR
    with their log times, in one batch message every ``every`` messages
    (:func:`batch_cdr`) and at :meth:`flush`."""

    def __init__(self, publisher, every: int):
        self.pub = publisher
        self.every = int(every)
        self.entries: List[tuple] = []

    def add(self, t_ns: int, cdr: bytes, wall_ns: int = 0):
        self.entries.append((t_ns, wall_ns, cdr))
        if len(self.entries) >= self.every:
            self.flush()

    def flush(self):
        if self.entries:
            self.pub.publish(batch_cdr(self.entries))
            self.entries = []


#: type name -> fast CDR serializer (byte-identical to the typestore's serialize_cdr).
SERIALIZERS: Dict[str, Callable] = {
    'sensor_msgs/msg/JointState': ser_joint_state,
    'geometry_msgs/msg/PoseStamped': ser_pose_stamped,
    'geometry_msgs/msg/PoseWithCovarianceStamped': ser_pose_cov_stamped,
    'geometry_msgs/msg/WrenchStamped': ser_wrench_stamped,
    'geometry_msgs/msg/PointStamped': ser_point_stamped,
    'rosgraph_msgs/msg/Clock': ser_clock,
    'std_msgs/msg/String': ser_string,
    'std_msgs/msg/Float64MultiArray': ser_float64_multiarray,
    'tf2_msgs/msg/TFMessage': ser_tf_message,
}


def serialize(msg, type_name: str) -> bytes:
    """CDR bytes of an embedded-runtime message (fast path where there is one)."""
    fast = SERIALIZERS.get(type_name)
    if fast is not None:
        return fast(msg)
    return M.typestore().serialize_cdr(msg, type_name)


__all__ = ['Wire', 'SERIALIZERS', 'serialize', 'joint_state_cdr', 'float64_array_cdr', 'clock_cdr',
           'wrench_stamped_cdr',
           'batch_cdr', 'batch_entries', 'BatchWriter',
           'pose_stamped_cdr', 'JointStateDecoder', 'JointStateView', 'Float64ArrayDecoder', 'CdrError']
