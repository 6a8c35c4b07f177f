"""Messages of the node graph on the wire: fast builders for both runtimes and fast CDR.

The nodes publish up to ten messages per sampling period (5 kHz), so the generic
:func:`biped_sim.ros.messages.make` (which fills defaults and converts every field, ~20 us
for a JointState) and the typestore's generic ``serialize_cdr`` (~15 us) would dominate a
run.  This module gives

* :class:`Wire`: builders of the handful of message types the nodes use.  Embedded
  runtime: the ``rosbags`` Jazzy typestore dataclasses built directly (every field given,
  float arrays as float64 ``numpy`` arrays -- what ``make`` would produce); rclpy: the real
  message classes through ``messages.make(..., 'rclpy')``;
* :data:`SERIALIZERS`: CDR (little endian, XCDR1, as rosbag2 stores it) of those types,
  byte-identical to ``typestore().serialize_cdr`` (checked in the tests), used by the
  recorder node; any other type falls back to the typestore.
"""

from __future__ import annotations

import math
import struct
from typing import Callable, Dict, Iterable, Sequence

import numpy as np

from biped_sim.ros import messages as M
from biped_sim.ros.runtime import EMBEDDED, RCLPY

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


def _f64(a) -> np.ndarray:
    # taken by reference when already a float64 array: callers pass fresh arrays and never
    # mutate them afterwards (messages are shared by reference, as ROS 2 intra-process)
    return np.asarray(a, dtype=np.float64)


# ---------------------------------------------------------------------------- builders


class Wire:
    """Message builders of one runtime (``'embedded'`` or ``'rclpy'``)."""

    def __init__(self, runtime: str = EMBEDDED):
        if runtime not in (EMBEDDED, RCLPY):
            raise ValueError(f'unknown runtime {runtime!r}')
        self.runtime = runtime
        self._hcache = {}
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

    # -- helpers -----------------------------------------------------------------------
    def _make(self, type_name, **fields):
        return M.make(type_name, self.runtime, **fields)

    def time(self, ns: int):
        sec, nsec = _split_ns(ns)
        if self.runtime == EMBEDDED:
            return self._Time(sec=sec, nanosec=nsec)
        return self._make('builtin_interfaces/msg/Time', sec=sec, nanosec=nsec)

    def header(self, ns: int, frame_id: str):
        if self.runtime == EMBEDDED:
            # messages are never mutated once built: one header per (stamp, frame) is shared
            hit = self._hcache.get(frame_id)
            if hit is not None and hit[0] == ns:
                return hit[1]
            h = self._Header(stamp=self.time(ns), frame_id=frame_id)
            self._hcache[frame_id] = (ns, h)
            return h
        sec, nsec = _split_ns(ns)
        return self._make('std_msgs/msg/Header', stamp={'sec': sec, 'nanosec': nsec},
                          frame_id=frame_id)

    @staticmethod
    def _hdict(ns, frame_id):
        sec, nsec = _split_ns(ns)
        return {'stamp': {'sec': sec, 'nanosec': nsec}, 'frame_id': frame_id}

    # -- messages ----------------------------------------------------------------------
    def clock(self, ns: int):
        if self.runtime == EMBEDDED:
            return self._Clock(clock=self.time(ns))
        sec, nsec = _split_ns(ns)
        return self._make('rosgraph_msgs/msg/Clock', clock={'sec': sec, 'nanosec': nsec})

    def string(self, text: str):
        if self.runtime == EMBEDDED:
            return self._String(data=text)
        return self._make('std_msgs/msg/String', data=text)

    def joint_state(self, ns: int, frame_id: str, names: Sequence[str], position, velocity,
                    effort=()):
        """``names`` and the arrays are taken by reference: do not mutate them afterwards."""
        if self.runtime == EMBEDDED:
            return self._JointState(header=self.header(ns, frame_id), name=names,
                                    position=_f64(position), velocity=_f64(velocity),
                                    effort=_f64(effort))
        return self._make('sensor_msgs/msg/JointState', header=self._hdict(ns, frame_id),
                          name=list(names), position=[float(x) for x in position],
                          velocity=[float(x) for x in velocity],
                          effort=[float(x) for x in effort])

    def pose_stamped(self, ns: int, frame_id: str, p, q):
        if self.runtime == EMBEDDED:
            pose = self._Pose(position=self._Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                              orientation=self._Quat(x=float(q[0]), y=float(q[1]),
                                                     z=float(q[2]), w=float(q[3])))
            return self._PoseStamped(header=self.header(ns, frame_id), pose=pose)
        return self._make('geometry_msgs/msg/PoseStamped', header=self._hdict(ns, frame_id),
                          pose=_pose_dict(p, q))

    def pose_cov_stamped(self, ns: int, frame_id: str, p, q, covariance=None):
        cov = np.zeros(36) if covariance is None else _f64(covariance).reshape(36)
        if self.runtime == EMBEDDED:
            pose = self._Pose(position=self._Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                              orientation=self._Quat(x=float(q[0]), y=float(q[1]),
                                                     z=float(q[2]), w=float(q[3])))
            return self._PoseCovStamped(header=self.header(ns, frame_id),
                                        pose=self._PoseCov(pose=pose, covariance=cov))
        return self._make('geometry_msgs/msg/PoseWithCovarianceStamped',
                          header=self._hdict(ns, frame_id),
                          pose={'pose': _pose_dict(p, q), 'covariance': cov.tolist()})

    def wrench_stamped(self, ns: int, frame_id: str, force, torque=(0.0, 0.0, 0.0)):
        if self.runtime == EMBEDDED:
            w = self._Wrench(force=self._Vec(x=float(force[0]), y=float(force[1]),
                                             z=float(force[2])),
                             torque=self._Vec(x=float(torque[0]), y=float(torque[1]),
                                              z=float(torque[2])))
            return self._WrenchStamped(header=self.header(ns, frame_id), wrench=w)
        return self._make('geometry_msgs/msg/WrenchStamped', header=self._hdict(ns, frame_id),
                          wrench={'force': _xyz(force), 'torque': _xyz(torque)})

    def point_stamped(self, ns: int, frame_id: str, p):
        if self.runtime == EMBEDDED:
            return self._PointStamped(header=self.header(ns, frame_id),
                                      point=self._Point(x=float(p[0]), y=float(p[1]),
                                                        z=float(p[2])))
        return self._make('geometry_msgs/msg/PointStamped', header=self._hdict(ns, frame_id),
                          point=_xyz(p))

    def float64_array(self, data, dims: Sequence[tuple]):
        """``dims``: (label, size, stride) of each dimension."""
        if self.runtime == EMBEDDED:
            layout = self._Layout(dim=[self._Dim(label=lab, size=int(s), stride=int(st))
                                       for lab, s, st in dims], data_offset=0)
            return self._F64MA(layout=layout, data=_f64(data))
        return self._make('std_msgs/msg/Float64MultiArray',
                          layout={'dim': [{'label': lab, 'size': int(s), 'stride': int(st)}
                                          for lab, s, st in dims], 'data_offset': 0},
                          data=[float(x) for x in data])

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
        items = []
        for ns, parent, child, t, q in transforms:
            items.append(self._make(
                'geometry_msgs/msg/TransformStamped', header=self._hdict(ns, parent),
                child_frame_id=child,
                transform={'translation': _xyz(t),
                           'rotation': {'x': float(q[0]), 'y': float(q[1]), 'z': float(q[2]),
                                        'w': float(q[3])}}))
        return self._make('tf2_msgs/msg/TFMessage', transforms=items)

    def diagnostic(self, level: int, name: str, message: str, hardware_id: str,
                   values: Dict[str, str]):
        if self.runtime == EMBEDDED:
            return self._Diag(level=int(level), name=name, message=message,
                              hardware_id=hardware_id,
                              values=[self._KV(key=k, value=str(v)) for k, v in values.items()])
        return self._make('diagnostic_msgs/msg/DiagnosticStatus', level=bytes([int(level)]),
                          name=name, message=message, hardware_id=hardware_id,
                          values=[{'key': k, 'value': str(v)} for k, v in values.items()])


def _xyz(v):
    return {'x': float(v[0]), 'y': float(v[1]), 'z': float(v[2])}


def _pose_dict(p, q):
    return {'position': _xyz(p),
            'orientation': {'x': float(q[0]), 'y': float(q[1]), 'z': float(q[2]),
                            'w': float(q[3])}}


# ------------------------------------------------------------------------- rotations


def quat_from_matrix(R) -> tuple:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (
        (float(R[0][0]), float(R[0][1]), float(R[0][2])),
        (float(R[1][0]), float(R[1][1]), float(R[1][2])),
        (float(R[2][0]), float(R[2][1]), float(R[2][2])))
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return (x / n, y / n, z / n, w / n)


def matrix_from_quat(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quat_axis_angle(axis, angle: float) -> tuple:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` about the unit ``axis``."""
    h = 0.5 * float(angle)
    s = math.sin(h)
    return (float(axis[0]) * s, float(axis[1]) * s, float(axis[2]) * s, math.cos(h))


# ------------------------------------------------------------------------------- CDR


def _string(text: str, pos: int):
    """CDR of a string at ``pos`` (aligned to 4 first): (bytes, new pos)."""
    pad = (-pos) & 3
    raw = text.encode('utf-8')
    return _ZEROS[:pad] + _P_U32(len(raw) + 1) + raw + b'\x00', pos + pad + 4 + len(raw) + 1


_HDR_CACHE: Dict[str, bytes] = {}


def _header(h, pos: int):
    """CDR of a std_msgs/Header starting at ``pos`` (aligned to 4)."""
    pad = (-pos) & 3
    frame = h.frame_id
    tail = _HDR_CACHE.get(frame)
    if tail is None:
        raw = frame.encode('utf-8')
        tail = _HDR_CACHE[frame] = _P_U32(len(raw) + 1) + raw + b'\x00'
    st = h.stamp
    return _ZEROS[:pad] + _P_TIME(st.sec, st.nanosec) + tail, pos + pad + 8 + len(tail)


def _f64_seq(arr, pos: int):
    a = np.ascontiguousarray(arr, dtype='<f8')
    n = a.shape[0]
    pad = (-pos) & 3
    out = _ZEROS[:pad] + _P_U32(n)
    pos += pad + 4
    if n:
        pad = (-pos) & 7
        out += _ZEROS[:pad] + a.tobytes()
        pos += pad + 8 * n
    return out, pos


_JS_NAMES: Dict[tuple, bytes] = {}


def ser_joint_state(m) -> bytes:
    h, pos = _header(m.header, 0)
    key = (pos & 3, tuple(m.name))
    names = _JS_NAMES.get(key)
    if names is None:
        parts = []
        p = pos
        pad = (-p) & 3
        parts.append(_ZEROS[:pad] + _P_U32(len(m.name)))
        p += pad + 4
        for s in m.name:
            b, p = _string(s, p)
            parts.append(b)
        names = _JS_NAMES[key] = b''.join(parts)
    pos += len(names)
    out = [_ENC, h, names]
    for arr in (m.position, m.velocity, m.effort):
        b, pos = _f64_seq(arr, pos)
        out.append(b)
    return b''.join(out)


def _pose7(pose):
    p, q = pose.position, pose.orientation
    return _P_7D(p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def ser_pose_stamped(m) -> bytes:
    h, pos = _header(m.header, 0)
    return b''.join((_ENC, h, _ZEROS[:(-pos) & 7], _pose7(m.pose)))


def ser_pose_cov_stamped(m) -> bytes:
    h, pos = _header(m.header, 0)
    cov = np.ascontiguousarray(m.pose.covariance, dtype='<f8').tobytes()
    return b''.join((_ENC, h, _ZEROS[:(-pos) & 7], _pose7(m.pose.pose), cov))


def ser_wrench_stamped(m) -> bytes:
    h, pos = _header(m.header, 0)
    f, t = m.wrench.force, m.wrench.torque
    return b''.join((_ENC, h, _ZEROS[:(-pos) & 7], _P_6D(f.x, f.y, f.z, t.x, t.y, t.z)))


def ser_point_stamped(m) -> bytes:
    h, pos = _header(m.header, 0)
    p = m.point
    return b''.join((_ENC, h, _ZEROS[:(-pos) & 7], _P_3D(p.x, p.y, p.z)))


def ser_clock(m) -> bytes:
    return _ENC + _P_TIME(m.clock.sec, m.clock.nanosec)


def ser_string(m) -> bytes:
    return _ENC + _string(m.data, 0)[0]


_MA_LAYOUT: Dict[tuple, tuple] = {}


def ser_float64_multiarray(m) -> bytes:
    lay = m.layout
    key = (tuple((d.label, d.size, d.stride) for d in lay.dim), lay.data_offset)
    hit = _MA_LAYOUT.get(key)
    if hit is None:
        parts = [_P_U32(len(lay.dim))]
        p = 4
        for d in lay.dim:
            b, p = _string(d.label, p)
            pad = (-p) & 3
            parts.append(b + _ZEROS[:pad] + struct.pack('<II', d.size, d.stride))
            p += pad + 8
        parts.append(_P_U32(lay.data_offset))
        p += 4
        hit = _MA_LAYOUT[key] = (b''.join(parts), p)
    pre, pos = hit
    data, _ = _f64_seq(m.data, pos)
    return b''.join((_ENC, pre, data))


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


__all__ = ['Wire', 'SERIALIZERS', 'serialize', 'quat_from_matrix', 'matrix_from_quat',
           'quat_axis_angle']
