"""The ``recorder`` node: every topic of the table into a rosbag2 MCAP bag
(``ros2 run vla_biped recorder``).

Writes with :class:`vla_biped.ros.recorder.BagRecorder` (profile ros2, ros2msg schemas, cdr
messages, offered QoS metadata, metadata.yaml at close; chunks with CRCs so that a SIGKILL
loses at most the chunk in progress).  Every message's log time is the **simulated** time
at its publication, in integer ns:

* embedded runtime (``biped walk``): the recorder taps the context
  (``EmbeddedContext.add_tap``) and writes each message at its publication, with the sim
  time then, serialized by the fast CDR of :mod:`vla_biped.nodes.wire`;
* rclpy (a process of the node graph): one *raw* subscription per topic (the CDR as it came
  off the wire, no deserialization), reliable and KEEP_ALL, so nothing is dropped.  The log
  time is the simulated time at publication, as on the embedded runtime: the stamp of the
  last time mark -- ``/clock`` or ``/joint_states`` (``topics.CLOCK_RULE``) -- the plant
  published before the message was published (the DDS source timestamps, one host's clock;
  the plant publishes a ``/clock`` before any event or on-change message of a period and
  waits in lockstep for the command, so that order is causal).  A message is written once
  both mark topics have delivered a mark published after it (each reader delivers in
  order, so every earlier mark is known then), or at the end.  The vision node is off the
  lockstep (the controller takes the head pose from the state), so the marks cannot time
  its messages: they are logged at the state they answer, as on the embedded runtime --
  ideal vision: ``/head_pose`` at its stamp; camera: an estimate or a ``frame_lost`` report
  at the release instant of its image (``latency_s`` after it, on the period grid, from the
  settings of the ``vision_mode`` report that comes first); ``vision_mode`` at its
  ``t_ns``.  Where ``tf2_msgs`` is not
  installed (the PyPI wheels) nobody can publish ``/tf`` and ``/tf_static``; the recorder
  then derives them from the recorded state as the embedded graph publishes them (the
  plant's world -> pelvis every ``tf_decimation`` periods and at the end of the run,
  robot_state_publisher's link transforms at ``publish_frequency``, the fixed joints once),
  and writes ``/robot_description`` (``derive_tf``: auto | true | false).

Parameters: ``bag_path`` (the bag directory; '' = ``vla_biped_<date>_<time>`` in the current
directory; it must not exist), ``compression`` (zstd | lz4 | none, per chunk),
``chunk_size`` [bytes], ``flush_interval_s`` (simulated seconds after which a chunk is
ended even if not full: the most a SIGKILL loses; 0 = only by size), ``topics`` (default:
every topic of the table; on rclpy every topic is subscribed all the same and the others
dropped, so that the plant's start handshake, which waits for the recorder on each of its
topics, is complete).  The bag is finished by :meth:`close` (on destroy, so on
Ctrl-C / SIGTERM under ``run_node``, after :meth:`drain` has taken what is still in flight).
"""

from __future__ import annotations

import bisect
import heapq
import struct
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from biped_sim.frames import point_world, quat_axis_angle, quat_from_matrix
from vla_biped.ros import ParamError, RecorderError, RosRuntimeError
from vla_biped.ros.recorder import BagRecorder
from vla_biped.ros.qos import QosProfile
from vla_biped.ros.runtime import EMBEDDED, NodeBase, run_node

from . import topics as T
from .wire import SERIALIZERS, JointStateDecoder, Wire, batch_entries

_STAMP = struct.Struct('<iI').unpack_from
#: what the recorder asks of every topic on rclpy: nothing may be dropped
RECORD_QOS = QosProfile(depth=1, history='keep_all')
DERIVED = ('/tf', '/tf_static', '/robot_description')
#: the vision node's topics: off the lockstep, timed by the state they answer (module doc)
VISION_TOPICS = ('/head_pose', '/head_pose/status')
#: what comes every period (or every few): taken at every pass of RecorderNode.take_waiting
HOT_TOPICS = ('/clock', '/joint_states', '/effort_controller/commands')


class RecorderNode(NodeBase):
    """The recorder node (see the module doc).  ``custom_data``: extra bag metadata."""

    #: run_node: rclpy 7.1.6's EventsExecutor fails on raw subscriptions with message info
    events_executor = False

    def __init__(self, *, node_name: str = 'recorder', custom_data: Optional[dict] = None,
                 **kwargs):
        # log times come from the stamps (as `ros2 bag record` without --use-sim-time): on
        # rclpy its clock does not follow /clock, which it records all the same
        super().__init__(node_name, use_sim_time=False, **kwargs)
        par = self.declare_parameter
        fqn = self.get_fully_qualified_name()
        bag_path = par('bag_path', '').value
        compression = par('compression', 'zstd').value
        chunk_size = par('chunk_size', 1 << 20).value
        flush_s = par('flush_interval_s', 1.0).value
        names = par('topics', [t.name for t in T.TOPICS]).value
        # extra bag metadata (rosbag2 custom_data) as 'key=value' strings, e.g. the run's
        # case and gains, which biped analyze reports
        meta = par('metadata', ['vla_biped.source=rclpy']).value
        bad = [m for m in meta if '=' not in m]
        if bad:
            raise ParamError(f"{fqn}: parameter 'metadata' takes 'key=value' strings, got "
                             f'{bad}', name='metadata')
        if self.runtime != EMBEDDED:
            custom_data = dict((m.split('=', 1) for m in meta), **(custom_data or {}))
        unknown = [n for n in names if n not in T.TOPIC_BY_NAME]
        if unknown:
            raise ParamError(f"{fqn}: parameter 'topics' names unknown topic(s) {unknown}; the "
                             f'table has {[t.name for t in T.TOPICS]}', name='topics')
        if not bag_path:
            bag_path = time.strftime('vla_biped_%Y_%m_%d-%H_%M_%S')
        self.topics = {n: (T.topic(n).type, T.topic(n).qos) for n in names}
        try:
            self.bag = BagRecorder(
                Path(bag_path), self.topics, chunk_size=chunk_size, compression=compression,
                flush_interval_ns=int(flush_s * 1e9) if flush_s > 0 else None,
                custom_data=dict(custom_data or {}, **{'vla_biped.recorder': fqn}))
        except RecorderError as exc:
            raise RecorderError(f'{fqn}: {exc}') from exc
        self.path = self.bag.path
        self._tap = None
        self.derive = None
        derive = par('derive_tf', 'auto').value
        #: rclpy: the lockstep's state and command and the contact forces from the plant's and
        #: the controller's batches (topics.BATCHED_TOPICS); false: as a reader of the topics themselves (a
        #: graph whose writers send no batches; costs the lockstep a delivery per message)
        batches = par('lockstep_batches', True).value
        if not isinstance(batches, bool):
            raise ParamError(f"{fqn}: parameter 'lockstep_batches' must be a bool, got {batches!r}",
                             name='lockstep_batches')
        self.lockstep_batches = batches
        if derive not in ('auto', 'true', 'false'):
            raise ParamError(f"{fqn}: parameter 'derive_tf' must be auto, true or false, got "
                             f'{derive!r}', name='derive_tf')
        tf_dec = par('tf_decimation', 50).value
        self._config = par('config', '').value if self.runtime != EMBEDDED else ''
        rsp_hz = par('publish_frequency', 100.0).value
        if self.runtime == EMBEDDED:
            # the bag's own tap: one call per message, straight into the chunk in progress
            self._tap_fn = self.bag.make_tap(SERIALIZERS)
            self._tap = self.context.add_tap(self._tap_fn, topics=list(self.topics))
            return
        from vla_biped.ros import messages as M

        if derive == 'true' or (derive == 'auto'
                                and not M.rclpy_available('tf2_msgs/msg/TFMessage')):
            from .plant_node import model_for

            model = model_for(self._config)
            self.derive = TfDerivation(model, tf_decimation=tf_dec, publish_frequency=rsp_hz)
            # its compiled kernels loaded now, before the subscriptions exist (a first call
            # in the run would hold the recorder up for seconds: a backlog to catch up)
            self.derive.warm_up()
            self.get_logger().warning(
                'tf2_msgs is not installed: /tf, /tf_static and /robot_description are '
                'derived from the recorded state (as the plant and robot_state_publisher '
                'publish them)')
        self._mark_w: List[int] = []       # source timestamps of the time marks (sorted)
        self._mark_t: List[int] = []       # their stamps
        self._mark_last = {n: -1 for n in T.TIME_MARK_TOPICS}   # newest mark per topic
        self._safe_w = -1                  # marks published before this have all arrived
        self._pending: List[tuple] = []    # heap of (source timestamp, n, topic, cdr) not yet timed
        self._n_in = 0
        self._vision_pending: List[tuple] = []   # (topic, cdr) until the vision mode is known
        self._vision_release = None        # image time -> log time, once the mode is known
        self._dt_ns = None
        self._last_rx = time.monotonic()
        self._run_end = None
        #: (rclpy subscription, callback) of every raw subscription, for :meth:`take_waiting`
        self._raw_subs: List[tuple] = []
        # every topic of the table is subscribed, also those ``topics`` leaves out (taken and
        # dropped; the time marks are still used): the plant's start handshake waits for the
        # recorder on each of its topics, and cannot know which this one records
        subscribed = {t.name: t.type for t in T.TOPICS
                      if not (self.derive is not None and t.name in DERIVED)
                      and not (self.lockstep_batches and t.name in T.BATCHED_TOPICS)}
        self._hot_subs = []
        # the lockstep's state and command and the contact forces come in batches of their
        # CDR (topics.batch_topic): a reader of each would cost the plant or the controller a
        # delivery per message
        for n in (T.BATCHED_TOPICS if self.lockstep_batches else ()):
            cb = self._batch_callback(n)
            sub = self.create_subscription(T.BATCH_TYPE, T.batch_topic(n), cb, RECORD_QOS, raw=True)
            self._raw_subs.append((sub._sub, cb))
            self._hot_subs.append((sub._sub, cb))
        for n, type_name in subscribed.items():
            cb = self._raw_callback(n) if (n in self.topics or n in T.TIME_MARK_TOPICS) else _drop
            sub = self.create_subscription(type_name, n, cb, RECORD_QOS, raw=True)
            self._raw_subs.append((sub._sub, cb))
            if n in HOT_TOPICS:     # taken at every pass (the others every 8th)
                self._hot_subs.append((sub._sub, cb))
        self._passes = 0
        if self.derive is not None:
            self._write_derived(self.derive.static())

    def _write_derived(self, items):
        """Write the recorded ones of derived ``(topic, log time, CDR)`` messages."""
        for topic, t, data in items:
            if topic in self.topics:
                self.bag.write(topic, data, t)

    def _on_tap(self, topic, type_name, msg, t_ns):
        """What the tap does with one message (the tap is :meth:`BagRecorder.make_tap`'s)."""
        self._tap_fn(topic, type_name, msg, t_ns)

    # ---------------------------------------------------------------- rclpy
    def _mark(self, topic: str, w: int, t: int):
        """A time mark: the message of mark topic ``topic`` published at source timestamp
        ``w`` [ns, wall] is the state at sim time ``t``; then every pending message published
        before every mark topic's newest is written."""
        mw = self._mark_w
        if not mw or w > mw[-1]:
            mw.append(w)
            self._mark_t.append(t)
        else:       # the other mark topic delivered a later one first
            i = bisect.bisect_right(mw, w)
            mw.insert(i, w)
            self._mark_t.insert(i, t)
        last = self._mark_last
        last[topic] = w
        safe = min(last.values())
        if safe > self._safe_w:       # every mark before it has arrived
            self._safe_w = safe
            self._resolve(safe)

    def _batch_callback(self, topic):
        write = self.bag.cdr_writer(topic) if topic in self.topics else None
        state = topic == '/joint_states'
        derive = self.derive if state else None

        def cb(data, info):
            self._last_rx = time.monotonic()
            for t, w, cdr in batch_entries(data):
                if write is not None:
                    write(cdr, t)
                if derive is not None:
                    self._write_derived(derive.on_state(cdr))
                if state:       # the plant's wall time just after it published the state
                    self._mark(topic, w, t)
        return cb

    def _raw_callback(self, topic):
        if topic in T.TIME_MARK_TOPICS:
            record = topic in self.topics
            derive = self.derive if topic == '/joint_states' else None   # lockstep_batches false

            def cb(data, info):
                self._last_rx = time.monotonic()
                sec, nsec = _STAMP(data, 4)
                t = sec * 1_000_000_000 + nsec
                if record:
                    self.bag.write(topic, data, t)
                if derive is not None:
                    self._write_derived(derive.on_state(data))
                self._mark(topic, info['source_timestamp'], t)
            return cb

        if topic in VISION_TOPICS:
            def cb(data, info):
                self._last_rx = time.monotonic()
                self._vision_pending.append((info['source_timestamp'], topic, data))
                self._resolve_vision()
            return cb

        def cb(data, info):
            self._last_rx = time.monotonic()
            self._n_in += 1
            heapq.heappush(self._pending, (info['source_timestamp'], self._n_in, topic, data))
            if topic == '/gait/events' and b'run_end' in data:
                self._run_end = data
        return cb

    def _status(self, data):
        from rclpy.serialization import deserialize_message

        from vla_biped.ros import messages as M

        return deserialize_message(data, M.message_class('diagnostic_msgs/msg/DiagnosticStatus',
                                                         'rclpy'))

    def _resolve_vision(self, final: bool = False):
        """Write the vision node's messages at the state they answer (module doc); at the
        end, those still untimed (no ``vision_mode`` report came) by the time marks."""
        if self._vision_release is None:
            for _w, topic, data in self._vision_pending:
                if topic != '/head_pose/status':
                    continue
                m = self._status(data)
                if m.name != 'vision_mode':
                    continue
                vals = {kv.key: kv.value for kv in m.values}
                if m.message == 'camera':
                    if self._dt_ns is None:
                        from .plant_node import model_for
                        self._dt_ns = int(model_for(self._config).config.sampling_time_ns)
                    from biped_vision.simulated import release_ns

                    lat, dt = int(round(float(vals.get('latency_s', 0.0)) * 1e9)), self._dt_ns
                    self._vision_release = lambda s, lat=lat, dt=dt: release_ns(s, latency_ns=lat, dt_ns=dt)
                else:
                    self._vision_release = lambda s: s
                break
        if self._vision_release is None and not final:
            return
        for w, topic, data in self._vision_pending:
            if self._vision_release is None:
                t = self._time_of(w)
            elif topic == '/head_pose':
                sec, nsec = _STAMP(data, 4)
                t = self._vision_release(sec * 1_000_000_000 + nsec)
            else:
                m = self._status(data)
                vals = {kv.key: kv.value for kv in m.values}
                try:
                    t = int(vals.get('t_ns', ''))
                except ValueError:
                    t = self._time_of(w)
                else:
                    if m.name != 'vision_mode':
                        t = self._vision_release(t)
            self.bag.write(topic, data, t)
        self._vision_pending = []

    def _time_of(self, w: int) -> int:
        """Sim time at source timestamp ``w``: the stamp of the last time mark published at
        or before it (0 before the first, as use_sim_time before /clock)."""
        i = bisect.bisect_right(self._mark_w, w)
        return self._mark_t[i - 1] if i else 0

    def _resolve(self, w_mark: Optional[int]):
        """Write the pending messages published before ``w_mark`` (None: all), oldest
        first (``_pending`` is a heap on the source timestamp)."""
        pend = self._pending
        write, time_of = self.bag.write, self._time_of
        while pend and (w_mark is None or pend[0][0] < w_mark):
            w, _n, topic, data = heapq.heappop(pend)
            write(topic, data, time_of(w))

    def take_waiting(self, limit: int = 256) -> int:
        """rclpy: take what is waiting on the :data:`HOT_TOPICS` subscriptions (every 8th
        pass: on every subscription), up to ``limit`` messages a topic, straight from them (as the executor's own take does, without its
        wait set and task per message); returns the messages taken."""
        n = 0
        self._passes += 1
        subs = self._raw_subs if self._passes % 8 == 0 else self._hot_subs
        for sub, cb in subs:
            handle = sub.handle
            with handle:
                for _ in range(limit):
                    got = handle.take_message(sub.msg_type, True)
                    if got is None:
                        break
                    cb(*got)
                    n += 1
        return n

    #: run_node's spin: how long to sleep when nothing is waiting [s] (the recorder is off
    #: the lockstep: a message may wait this long, and the messages then come in batches),
    #: and how often the executor runs the node's other work (services, graph events) [s]
    POLL_S = 0.002
    EXECUTOR_S = 0.5

    def spin_once(self, executor, timeout_sec: float):
        """run_node's spin: take what is waiting on every subscription in one pass (see
        :meth:`take_waiting`), sleep :attr:`POLL_S` when nothing was; every
        :attr:`EXECUTOR_S` one non-blocking turn of the executor.  rclpy's
        SingleThreadedExecutor costs a wait set and a task per message -- the recorder takes
        two or three messages every 0.2 ms period and shares the cores with the lockstep --
        and the EventsExecutor of rclpy 7.1.6 fails on raw subscriptions."""
        _ = timeout_sec
        n = self.take_waiting()
        now = time.monotonic()
        if now - self._exec_t > self.EXECUTOR_S:
            self._exec_t = now
            executor.spin_once(timeout_sec=0.0)
        if not n:
            time.sleep(self.POLL_S)

    _exec_t = 0.0

    def drain(self, quiet_s: float = 0.3, max_s: float = 5.0):
        """Take what is still in flight (rclpy): spin until ``quiet_s`` without a message."""
        if self.runtime == EMBEDDED or self.bag.closed:
            return
        import rclpy

        t0 = time.monotonic()
        self._last_rx = t0
        while rclpy.ok(context=self.ros_node.context) and time.monotonic() - t0 < max_s:
            if not self.take_waiting():
                rclpy.spin_once(self.ros_node, timeout_sec=0.05)
            if time.monotonic() - self._last_rx > quiet_s:
                break

    @property
    def message_counts(self):
        return self.bag.message_counts

    def close(self):
        """Finish the bag (idempotent)."""
        if self._tap is not None:
            self.context.remove_tap(self._tap)
            self._tap = None
        if self.runtime != EMBEDDED and not self.bag.closed:
            self._resolve(None)
            self._resolve_vision(final=True)
            if self.derive is not None:
                self._write_derived(self.derive.final(self._run_end))
        self.bag.close()

    def destroy_node(self):
        self.close()
        super().destroy_node()


def _drop(data, info):
    pass


def parse_urdf_joints(urdf: str):
    """(moving, fixed) joints of a URDF: dicts name, type, parent, child, xyz, axis
    (the URDFs of this package have zero rpy on every joint)."""
    root = ET.fromstring(urdf)
    moving, fixed = [], []
    for j in root.iter('joint'):
        origin = j.find('origin')
        xyz = tuple(float(v) for v in (origin.get('xyz', '0 0 0') if origin is not None
                                        else '0 0 0').split())
        rpy = tuple(float(v) for v in (origin.get('rpy', '0 0 0') if origin is not None
                                        else '0 0 0').split())
        if any(rpy):
            raise RosRuntimeError(f"joint {j.get('name')}: non-zero rpy is not supported here")
        axis_el = j.find('axis')
        axis = tuple(float(v) for v in (axis_el.get('xyz') if axis_el is not None
                                         else '1 0 0').split())
        d = {'name': j.get('name'), 'type': j.get('type'), 'parent': j.find('parent').get('link'),
             'child': j.find('child').get('link'), 'xyz': xyz, 'axis': axis}
        (fixed if d['type'] == 'fixed' else moving).append(d)
    return moving, fixed


class TfDerivation:
    """/tf, /tf_static and /robot_description from the recorded state, as the embedded graph
    publishes them: the plant's world -> pelvis (its floating base, the same float operations
    on the same tree coordinates, so bit-identical) every ``tf_decimation`` periods and at
    the final state, then robot_state_publisher's parent -> child transform of every moving
    URDF joint on the grid of ``publish_frequency``; the fixed joints on /tf_static."""

    def __init__(self, model, *, tf_decimation: int, publish_frequency: float):
        from biped_sim.urdf import urdf_string

        from .plant_node import StateFrames

        self.model = model
        self.dt_ns = int(model.config.sampling_time_ns)
        self.tf_dec = int(tf_decimation)
        self.period_ns = int(round(1e9 / publish_frequency)) if publish_frequency > 0 else 0
        self.urdf = urdf_string(model)
        self.moving, self.fixed = parse_urdf_joints(self.urdf)
        self.wire = Wire('embedded')
        self._ser_tf = SERIALIZERS['tf2_msgs/msg/TFMessage']
        self._ser_str = SERIALIZERS['std_msgs/msg/String']
        self._next_rsp = 0
        self._index = None
        self._frames = StateFrames(model)
        self._plant_done = set()
        self._last = None                       # (stamp, js) of the newest state
        self._js_decoder = JointStateDecoder()

    def warm_up(self):
        """Derive from a scratch state once (the compiled kernels load), then forget it."""
        from .wire import joint_state_cdr

        root = self.model.tree().root
        n = len(T.STATE_JOINT_NAMES)
        z = np.zeros(n)
        data = joint_state_cdr(0, T.frame_of(root.side, root.pivot), T.STATE_JOINT_NAMES, z, z, z)
        self._plant_tf(0, data)
        self._rsp_tf(0, data)
        self._plant_done.clear()
        self._next_rsp = 0

    def static(self):
        """(topic, log time, cdr) of /robot_description and /tf_static (at t = 0)."""
        tf = self.wire.tf([(0, j['parent'], j['child'], j['xyz'], (0.0, 0.0, 0.0, 1.0))
                           for j in self.fixed])
        return [('/robot_description', 0, self._ser_str(self.wire.string(self.urdf))),
                ('/tf_static', 0, self._ser_tf(tf))]

    def on_state(self, data: bytes):
        """Derived (topic, log time, cdr) for a /joint_states (the full state)."""
        sec, nsec = _STAMP(data, 4)
        t = sec * 1_000_000_000 + nsec
        k = t // self.dt_ns
        out = []
        self._last = (t, data)
        if k % self.tf_dec == 0 and t not in self._plant_done:
            out.append(self._plant_tf(t, data))      # the plant publishes its /tf first
        if t >= self._next_rsp:
            out.append(self._rsp_tf(t, data))
        return out

    def final(self, run_end_cdr: Optional[bytes]):
        """The plant's /tf at the final state of a run that ended by duration or fall."""
        if run_end_cdr is None or self._last is None:
            return []
        from rclpy.serialization import deserialize_message

        from vla_biped.ros import messages as M

        ev = deserialize_message(run_end_cdr, M.message_class(
            'diagnostic_msgs/msg/DiagnosticStatus', 'rclpy'))
        t, js = self._last
        if ev.message not in ('duration', 'fall') or t in self._plant_done:
            return []
        return [self._plant_tf(t, js)]

    def _decode(self, data):
        # the CDR read in place (wire.JointStateDecoder: the layout of the last one kept)
        # -- an rclpy message of it cost more than the whole derivation
        return self._js_decoder(data)

    def _plant_tf(self, t, js_data):
        from .plant_node import BASE, WORLD

        js = self._decode(js_data)
        info, W = self._frames.of(js.header.frame_id, js.position)
        WR = self._frames.WR
        pel = point_world(WR, self._frames.Wp, info.pelvis, info.pelvis_com, W)
        self._plant_done.add(t)
        tf = self.wire.tf([(t, WORLD, BASE, pel, quat_from_matrix(WR[info.pelvis]))])
        return ('/tf', t, self._ser_tf(tf))

    def _rsp_tf(self, t, js_data):
        js = self._decode(js_data)
        self._next_rsp = (t // self.period_ns + 1) * self.period_ns if self.period_ns else t + 1
        if self._index is None or len(self._index) != len(js.name):
            self._index = {n: i for i, n in enumerate(js.name)}
        pos = js.position
        out = []
        for j in self.moving:
            i = self._index.get(j['name'])
            if i is not None:
                out.append((t, j['parent'], j['child'], j['xyz'],
                            quat_axis_angle(j['axis'], pos[i])))
        return ('/tf', t, self._ser_tf(self.wire.tf(out)))


def main(args=None):
    """``ros2 run vla_biped recorder --ros-args -p bag_path:=my_bag``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
