"""One node API, two runtimes: rclpy (real ROS 2 Jazzy) and an embedded lockstep runtime.

Node classes subclass :class:`NodeBase` and use only its methods::

    class Controller(NodeBase):
        def __init__(self, **kwargs):
            super().__init__('controller', **kwargs)
            self.kp = self.declare_parameter('kp', 50.0).value
            self.pub = self.create_publisher('std_msgs/msg/Float64MultiArray', 'torque', 10)
            self.create_subscription('sensor_msgs/msg/JointState', 'joint_states',
                                     self.on_state, 10)

        def on_state(self, msg):
            t_ns = self.get_clock().now()          # int ns of simulated time
            self.pub.publish(self.make('std_msgs/msg/Float64MultiArray', data=[...]))

    def main(args=None):
        run_node(Controller, args)

Runtime: a node given an :class:`EmbeddedContext` as ``context`` runs embedded (the
in-process lockstep graph of ``biped walk``); any other node is a real rclpy node (a process
of the node graph, :func:`run_node`).  The embedded runtime never imports rclpy.

Embedded runtime
----------------
An :class:`EmbeddedContext` is one ROS graph in one process and one thread:

* topics are in-process channels (name, message type, endpoints); a topic has one type,
  and using it with another is a :class:`~biped_sim.ros.TopicError` (ROS 2 would let the
  two never match -- here that is always a bug);
* every subscription owns a queue of its QoS depth (KEEP_LAST: the oldest message is
  dropped when a new one arrives on a full queue; the drop is counted);
* :meth:`EmbeddedContext.spin_once` delivers the messages that were queued when it was
  called, in publication order; one message reaches its subscriptions in node-creation
  order, then subscription-creation order.  Messages published from callbacks wait for the
  next spin.  Nothing depends on wall-clock time or threads, so a run is reproducible;
* messages are passed by reference (no copy, as ROS 2 intra-process): do not mutate a
  message after publishing it;
* the clock is simulated time: ``/clock`` (``rosgraph_msgs/msg/Clock``) sets it when a
  message is published there; before the first one it is 0, as rclpy's ROS time with
  ``use_sim_time`` before ``/clock``.  Every node has ``use_sim_time`` declared ``True``;
* taps (:meth:`EmbeddedContext.add_tap`) see every published message with the sim time of
  its publication -- the bag recorder uses them.

rclpy runtime
-------------
A thin adapter over ``rclpy.node.Node`` (composition: the rclpy node is ``node.ros_node``):
``create_publisher(get_message(type), topic, QoSProfile(depth=...))``,
``create_subscription(...)``, ``declare_parameter(name, value)``; the node is created with
``parameter_overrides=[Parameter('use_sim_time', Parameter.Type.BOOL, True)]`` so its clock
follows ``/clock``.  :func:`run_node` is the conventional thin ``main()``.  No timers are
offered on either runtime: lockstep is driven by message flow (the simulator node publishes
``/clock`` and state when it has stepped; the others react).
"""

from __future__ import annotations

import bisect
import collections
import importlib.util
import logging
import os
import re
import sys
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterable, List, Optional

from biped_sim.ros import ParamError, RosRuntimeError, TopicError
from biped_sim.ros import messages as _messages
from biped_sim.ros import params as _params
from biped_sim.ros.qos import CLOCK_QOS, QosLike, QosProfile, qos_profile

RCLPY = 'rclpy'
EMBEDDED = 'embedded'
CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
_BUILTIN_TOPICS = {'/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
                   '/rosout': 'rcl_interfaces/msg/Log'}

# ----------------------------------------------------------------------- selection


def rclpy_importable() -> bool:
    """Whether ``rclpy`` can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec('rclpy') is not None
    except (ImportError, ValueError):
        return False


# ---------------------------------------------------------------------- small types


class TimeNs(int):
    """Integer nanoseconds of simulated time, with rclpy-like conveniences."""

    @property
    def nanoseconds(self) -> int:
        return int(self)

    @property
    def seconds(self) -> float:
        return int(self) * 1e-9

    def to_msg(self, runtime: str = EMBEDDED):
        """``builtin_interfaces/msg/Time`` of this time."""
        return _messages.time_msg(int(self), runtime)


@dataclass(frozen=True)
class Parameter:
    """A declared parameter: ``name``, ``value`` and ROS 2 ``type_`` ('double', ...)."""

    name: str
    value: Any
    type_: str


class _Clock:
    def __init__(self, now: Callable[[], int]):
        self._now = now

    def now(self) -> TimeNs:
        """Current simulated time in integer ns."""
        return TimeNs(self._now())


class _Logger:
    """rclpy-style logger over :mod:`logging` (``warn`` and rclpy's keyword options accepted)."""

    def __init__(self, name: str):
        self._log = logging.getLogger(name)
        self.name = name

    def _emit(self, level, msg, kwargs):
        self._log.log(level, '%s', msg)
        return True

    def debug(self, msg, **kwargs):
        return self._emit(logging.DEBUG, msg, kwargs)

    def info(self, msg, **kwargs):
        return self._emit(logging.INFO, msg, kwargs)

    def warning(self, msg, **kwargs):
        return self._emit(logging.WARNING, msg, kwargs)

    warn = warning

    def error(self, msg, **kwargs):
        return self._emit(logging.ERROR, msg, kwargs)

    def fatal(self, msg, **kwargs):
        return self._emit(logging.CRITICAL, msg, kwargs)


# ------------------------------------------------------------------------ names

_TOKEN = r'[A-Za-z_][A-Za-z0-9_]*'
_NODE_NAME_RE = re.compile(_TOKEN)
_NAMESPACE_RE = re.compile(rf'/|(/{_TOKEN})+')
_TOPIC_RE = re.compile(rf'(/{_TOKEN})+')


def normalize_namespace(namespace: Optional[str]) -> str:
    ns = namespace or '/'
    if not ns.startswith('/'):
        ns = '/' + ns
    if len(ns) > 1:
        ns = ns.rstrip('/')
    if not _NAMESPACE_RE.fullmatch(ns):
        raise RosRuntimeError(f'invalid namespace {namespace!r}')
    return ns


def fully_qualified_name(node_name: str, namespace: str = '/') -> str:
    ns = normalize_namespace(namespace)
    return f'/{node_name}' if ns == '/' else f'{ns}/{node_name}'


def expand_topic_name(topic: str, node_name: str, namespace: str = '/') -> str:
    """Absolute topic name of ``topic`` for a node (``~`` is the node, relative names join
    the namespace), validated as rcl does (tokens ``[A-Za-z_][A-Za-z0-9_]*``)."""
    if not isinstance(topic, str) or not topic:
        raise TopicError(f'invalid topic name {topic!r}')
    fqn = fully_qualified_name(node_name, namespace)
    ns = normalize_namespace(namespace)
    if topic == '~':
        name = fqn
    elif topic.startswith('~/'):
        name = fqn + topic[1:]
    elif topic.startswith('/'):
        name = topic
    else:
        name = ('' if ns == '/' else ns) + '/' + topic
    if not _TOPIC_RE.fullmatch(name):
        raise TopicError(f'invalid topic name {topic!r} (expanded: {name!r}): tokens must be '
                         'letters, digits and _, not start with a digit, separated by single /')
    return name


# ================================================================= embedded runtime


class _Topic:
    def __init__(self, name: str, type_name: str):
        self.name = name
        self.type_name = type_name
        self.publishers: List['_EmbeddedPublisher'] = []
        self.subscriptions: List['_EmbeddedSubscription'] = []
        self.implicit = 0  # endpoints like each node's /clock time source


class _EmbeddedPublisher:
    def __init__(self, ctx, node, topic: _Topic, qos: QosProfile):
        self._ctx = ctx
        self._node = node
        self._topic = topic
        self.topic_name = topic.name
        self.msg_type = topic.type_name
        self.qos = qos
        self.publish_count = 0

    @property
    def qos_depth(self) -> int:
        return self.qos.depth

    def publish(self, msg):
        if self._topic is None:
            raise RosRuntimeError(f'publisher on {self.topic_name} was destroyed')
        self._ctx._publish(self._topic, msg)
        self.publish_count += 1

    def get_subscription_count(self) -> int:
        return 0 if self._topic is None else len(self._topic.subscriptions)


class _EmbeddedSubscription:
    def __init__(self, node, topic: _Topic, callback, qos: QosProfile, key):
        self._node = node
        self._topic = topic
        self.topic_name = topic.name
        self.msg_type = topic.type_name
        self.callback = callback
        self.qos = qos
        self.queue = collections.deque(maxlen=qos.queue_limit)
        self.dropped = 0
        self.received = 0
        self.key = key  # (node creation index, subscription creation index)

    @property
    def qos_depth(self) -> int:
        return self.qos.depth

    def get_publisher_count(self) -> int:
        return 0 if self._topic is None else len(self._topic.publishers)


class EmbeddedContext:
    """One in-process ROS graph with a deterministic lockstep executor on simulated time.

    ``args`` are the global command-line arguments (``--ros-args`` sections: params files,
    ``-p`` rules, remaps), as ``rclpy.init(args=...)`` takes them.
    """

    def __init__(self, args: Optional[Iterable[str]] = None, *, start_time_ns: int = 0):
        self.ros_args = _params.parse_ros_args(args)
        self._topics: Dict[str, _Topic] = {}
        self._nodes: List['_EmbeddedNode'] = []
        self._node_counter = 0
        self._subs: List[_EmbeddedSubscription] = []
        self._seq = 0
        self._now_ns = int(start_time_ns)
        self._taps: List[tuple] = []
        self._clock_pub = None
        self._shut = False

    # -- graph ---------------------------------------------------------------------

    def _topic(self, name: str, type_name: str) -> _Topic:
        type_name = _messages.normalize_type_name(type_name)
        topic = self._topics.get(name)
        if topic is None:
            _messages.message_class(type_name)  # unknown type -> MessageError
            topic = self._topics[name] = _Topic(name, type_name)
        elif topic.type_name != type_name:
            raise TopicError(f'topic {name} has type {topic.type_name}; cannot use it as '
                             f'{type_name}')
        return topic

    def _gc_topic(self, topic: _Topic):
        if not (topic.publishers or topic.subscriptions or topic.implicit):
            self._topics.pop(topic.name, None)

    def topic_list(self, include_builtin: bool = False) -> Dict[str, str]:
        """``{name: type}`` of every topic with an endpoint, sorted (``ros2 topic list -t``).

        ``/clock`` is listed once a node exists (every node's time source subscribes to it,
        as in rclpy); ``include_builtin`` adds ``/parameter_events`` and ``/rosout``, which
        every rclpy node also has.
        """
        out = {n: t.type_name for n, t in self._topics.items()}
        if include_builtin and self._nodes:
            out.update(_BUILTIN_TOPICS)
        return dict(sorted(out.items()))

    def node_names(self) -> List[str]:
        """Fully qualified names of the live nodes, in creation order (``ros2 node list``)."""
        return [n.fqn for n in self._nodes]

    def subscriptions(self, topic: str) -> List[_EmbeddedSubscription]:
        t = self._topics.get(topic)
        return list(t.subscriptions) if t else []

    def publishers(self, topic: str) -> List[_EmbeddedPublisher]:
        t = self._topics.get(topic)
        return list(t.publishers) if t else []

    # -- time ------------------------------------------------------------------------

    def now_ns(self) -> int:
        """Current simulated time in ns (set by the latest ``/clock`` message)."""
        return self._now_ns

    def publish_clock(self, t_ns: int):
        """Publish ``rosgraph_msgs/msg/Clock`` at ``t_ns`` on ``/clock`` (advances the time)."""
        if self._clock_pub is None:
            topic = self._topic(CLOCK_TOPIC, CLOCK_TYPE)
            self._clock_pub = _EmbeddedPublisher(self, None, topic, CLOCK_QOS)
            topic.publishers.append(self._clock_pub)
        self._clock_pub.publish(_messages.make(CLOCK_TYPE, clock=_messages.time_msg(t_ns)))

    # -- taps --------------------------------------------------------------------------

    def add_tap(self, callback: Callable[[str, str, Any, int], None],
                topics: Optional[Iterable[str]] = None):
        """Call ``callback(topic, type_name, msg, log_time_ns)`` for every message published
        (on ``topics`` only, if given), at publication, with the sim time then.  Returns a
        handle for :meth:`remove_tap`."""
        handle = (callback, None if topics is None else frozenset(topics))
        self._taps.append(handle)
        return handle

    def remove_tap(self, handle):
        self._taps = [h for h in self._taps if h is not handle]

    # -- transport ---------------------------------------------------------------------

    def _publish(self, topic: _Topic, msg):
        if self._shut:
            raise RosRuntimeError('context is shut down')
        got = getattr(msg, '__msgtype__', None)
        if got != topic.type_name:
            raise TopicError(f'publishing {got or type(msg).__name__} on {topic.name}, '
                             f'whose type is {topic.type_name}')
        if topic.name == CLOCK_TOPIC:
            self._now_ns = _messages.time_ns(msg.clock)
        self._seq += 1
        for sub in topic.subscriptions:
            q = sub.queue
            if q.maxlen is not None and len(q) == q.maxlen:
                sub.dropped += 1
            q.append((self._seq, msg))
        for cb, only in tuple(self._taps):
            if only is None or topic.name in only:
                cb(topic.name, topic.type_name, msg, self._now_ns)

    def pending(self) -> int:
        """Messages queued for delivery."""
        return sum(len(s.queue) for s in self._subs)

    def spin_once(self) -> int:
        """Deliver every message queued at the time of the call; returns callbacks run.

        Order: publication order; for one message, node-creation order, then
        subscription-creation order.  Messages published by these callbacks are delivered
        by the next call.
        """
        if self._shut:
            raise RosRuntimeError('context is shut down')
        limit = self._seq
        done = 0
        while True:
            best = None
            best_seq = None
            for sub in self._subs:
                if sub.queue:
                    seq = sub.queue[0][0]
                    if seq <= limit and (best_seq is None or seq < best_seq):
                        best, best_seq = sub, seq
            if best is None:
                return done
            _, msg = best.queue.popleft()
            best.received += 1
            done += 1
            best.callback(msg)

    def spin_until(self, predicate: Callable[[], bool], *, max_spins: int = 1_000_000) -> int:
        """``spin_once`` until ``predicate()`` holds; returns the spins used.

        A :class:`~biped_sim.ros.RosRuntimeError` if nothing is left to deliver while the
        predicate is still false (the graph is stuck), or after ``max_spins``.
        """
        spins = 0
        while not predicate():
            if spins >= max_spins:
                raise RosRuntimeError(f'spin_until: predicate still false after {spins} spins')
            ran = self.spin_once()
            spins += 1
            if ran == 0 and not predicate():
                raise RosRuntimeError(
                    f'spin_until: no message left to deliver after {spins} spin(s) and the '
                    f'predicate is still false (t = {self._now_ns} ns)')
        return spins

    def spin_until_idle(self, *, max_spins: int = 1_000_000) -> int:
        """``spin_once`` until no message is queued; returns the spins used."""
        spins = 0
        while self.pending():
            if spins >= max_spins:
                raise RosRuntimeError(f'spin_until_idle: still busy after {spins} spins')
            self.spin_once()
            spins += 1
        return spins

    # -- nodes ---------------------------------------------------------------------------

    def _add_node(self, node: '_EmbeddedNode'):
        if node.fqn in self.node_names():
            raise RosRuntimeError(f'a node named {node.fqn} already exists in this context')
        if self._shut:
            raise RosRuntimeError('context is shut down')
        node.index = self._node_counter
        self._node_counter += 1
        self._nodes.append(node)
        topic = self._topic(CLOCK_TOPIC, CLOCK_TYPE)
        topic.implicit += 1

    def _remove_node(self, node: '_EmbeddedNode'):
        if node not in self._nodes:
            return
        self._nodes.remove(node)
        for sub in node.subs:
            if sub in self._subs:
                self._subs.remove(sub)
            sub._topic.subscriptions.remove(sub)
            self._gc_topic(sub._topic)
            sub._topic = None
        for pub in node.pubs:
            pub._topic.publishers.remove(pub)
            self._gc_topic(pub._topic)
            pub._topic = None
        clock = self._topics.get(CLOCK_TOPIC)
        if clock is not None:
            clock.implicit -= 1
            self._gc_topic(clock)

    def _add_subscription(self, sub: _EmbeddedSubscription):
        keys = [s.key for s in self._subs]
        self._subs.insert(bisect.bisect(keys, sub.key), sub)

    def shutdown(self):
        """Destroy every node; the context cannot be used afterwards."""
        for node in list(self._nodes):
            self._remove_node(node)
        self._shut = True

    @property
    def ok(self) -> bool:
        return not self._shut


_default_context: Optional[EmbeddedContext] = None


def get_default_context() -> EmbeddedContext:
    """The process-wide embedded context (created on first use, like rclpy's default)."""
    global _default_context
    if _default_context is None or not _default_context.ok:
        _default_context = EmbeddedContext(sys.argv)
    return _default_context


def reset_default_context(args: Optional[Iterable[str]] = None) -> EmbeddedContext:
    """Replace the default embedded context by a fresh one built from ``args``."""
    global _default_context
    if _default_context is not None and _default_context.ok:
        _default_context.shutdown()
    _default_context = EmbeddedContext(args)
    return _default_context


def _apply_remaps(remaps, node_name: str, fqn: str, name: str, namespace: str):
    """Name after the ``-r from:=to`` rules that apply to this node (first match wins)."""
    for node, frm, to in remaps:
        if node is not None and node not in (node_name, fqn):
            continue
        if frm.startswith('__'):
            continue
        try:
            if expand_topic_name(frm, node_name, namespace) == name:
                return expand_topic_name(to, node_name, namespace)
        except TopicError:
            continue
    return name


class _EmbeddedNode:
    runtime = EMBEDDED

    def __init__(self, node_name, namespace, context: EmbeddedContext, args,
                 parameter_overrides: Optional[Dict[str, Any]]):
        self.ctx = context
        local = _params.parse_ros_args(args) if args is not None else _params.RosArgs()
        self._remaps = list(local.remaps) + list(context.ros_args.remaps)
        for node, frm, to in self._remaps:  # __node / __ns special rules
            if node is not None and node != node_name:
                continue
            if frm == '__node':
                node_name = to
            elif frm == '__ns':
                namespace = to
        if not isinstance(node_name, str) or not _NODE_NAME_RE.fullmatch(node_name):
            raise RosRuntimeError(f'invalid node name {node_name!r}')
        self.name = node_name
        self.namespace = normalize_namespace(namespace)
        self.fqn = fully_qualified_name(node_name, self.namespace)
        self.index = -1
        self.pubs: List[_EmbeddedPublisher] = []
        self.subs: List[_EmbeddedSubscription] = []
        # global args first, then the node's own, then the constructor's (rclpy order)
        self.overrides: Dict[str, _params.Override] = {}
        self.overrides.update(context.ros_args.params.for_node(self.fqn))
        self.overrides.update(local.params.for_node(self.fqn))
        for pname, value in (parameter_overrides or {}).items():
            v, t = _params.normalize_value(value, name=pname, source='parameter_overrides')
            self.overrides[pname] = _params.Override(v, t, 'parameter_overrides')
        self.parameters: Dict[str, Parameter] = {}
        self.defaults: Dict[str, Any] = {}
        self.logger = _Logger('vla_biped' + self.fqn.replace('/', '.'))
        self.clock = _Clock(context.now_ns)
        # rclpy's TimeSource declares use_sim_time on every node; here it must be true
        if self.declare_parameter('use_sim_time', True).value is not True:
            raise RosRuntimeError(f'{self.fqn}: the embedded runtime runs on simulated time '
                                  'only; use_sim_time must stay true')
        context._add_node(self)

    def resolve(self, topic: str) -> str:
        name = expand_topic_name(topic, self.name, self.namespace)
        return _apply_remaps(self._remaps, self.name, self.fqn, name, self.namespace)

    def create_publisher(self, type_name, topic, qos):
        topic = self.ctx._topic(self.resolve(topic), type_name)
        pub = _EmbeddedPublisher(self.ctx, self, topic, qos)
        topic.publishers.append(pub)
        self.pubs.append(pub)
        return pub

    def create_subscription(self, type_name, topic, callback, qos):
        if not callable(callback):
            raise RosRuntimeError(f'subscription callback for {topic} is not callable')
        topic = self.ctx._topic(self.resolve(topic), type_name)
        sub = _EmbeddedSubscription(self, topic, callback, qos, (self.index, len(self.subs)))
        topic.subscriptions.append(sub)
        self.subs.append(sub)
        self.ctx._add_subscription(sub)
        return sub

    def declare_parameter(self, name, default):
        if not isinstance(name, str) or not name:
            raise ParamError(f'{self.fqn}: invalid parameter name {name!r}', name=name)
        if name in self.parameters:
            raise ParamError(f"{self.fqn}: parameter '{name}' is already declared", name=name)
        default, ptype = _params.normalize_value(default, name=name, source='default')
        value = default
        ov = self.overrides.get(name)
        if ov is not None:
            value = _params.check_override(name, ptype, ov.value, ov.source, default)
        param = Parameter(name, value, ptype)
        self.parameters[name] = param
        self.defaults[name] = default
        return param

    def get_parameter(self, name):
        try:
            return self.parameters[name]
        except KeyError:
            raise ParamError(f"{self.fqn}: parameter '{name}' is not declared",
                             name=name) from None

    def has_parameter(self, name):
        return name in self.parameters

    def now_ns(self):
        return self.ctx.now_ns()

    def destroy(self):
        self.ctx._remove_node(self)


# ==================================================================== rclpy runtime


class _RclpyPublisher:
    def __init__(self, pub, type_name, qos):
        self._pub = pub
        self.topic_name = pub.topic_name
        self.msg_type = type_name
        self.qos = qos

    @property
    def qos_depth(self):
        return self.qos.depth

    def publish(self, msg):
        self._pub.publish(msg)

    def get_subscription_count(self):
        return self._pub.get_subscription_count()


class _RclpySubscription:
    def __init__(self, sub, type_name, qos):
        self._sub = sub
        self.topic_name = sub.topic_name
        self.msg_type = type_name
        self.qos = qos

    @property
    def qos_depth(self):
        return self.qos.depth

    def get_publisher_count(self):
        return self._sub.get_publisher_count()


class _RclpyNode:
    """Adapter to ``rclpy.node.Node``; rclpy is imported here only."""

    runtime = RCLPY

    def __init__(self, node_name, namespace, context, args, parameter_overrides,
                 use_sim_time=True):
        from rclpy.node import Node
        from rclpy.parameter import Parameter as RclpyParameter

        overrides = []
        for pname, value in (parameter_overrides or {}).items():
            v, _ = _params.normalize_value(value, name=pname, source='parameter_overrides')
            overrides.append(RclpyParameter(pname, value=v))
        if use_sim_time:
            overrides.append(RclpyParameter('use_sim_time', RclpyParameter.Type.BOOL, True))
        self.node = Node(node_name, context=context, cli_args=args, namespace=namespace,
                         parameter_overrides=overrides)
        self.name = self.node.get_name()
        self.namespace = self.node.get_namespace()
        self.fqn = self.node.get_fully_qualified_name()
        self.logger = self.node.get_logger()
        self.defaults: Dict[str, Any] = {}

    def create_publisher(self, type_name, topic, qos):
        from biped_sim.ros.qos import to_rclpy

        cls = _messages.message_class(type_name, RCLPY)
        pub = self.node.create_publisher(cls, topic, to_rclpy(qos))
        return _RclpyPublisher(pub, _messages.normalize_type_name(type_name), qos)

    def create_subscription(self, type_name, topic, callback, qos, raw=False):
        from biped_sim.ros.qos import to_rclpy

        cls = _messages.message_class(type_name, RCLPY)
        sub = self.node.create_subscription(cls, topic, callback, to_rclpy(qos), raw=raw)
        return _RclpySubscription(sub, _messages.normalize_type_name(type_name), qos)

    def declare_parameter(self, name, default):
        from rclpy.exceptions import InvalidParameterTypeException

        default, ptype = _params.normalize_value(default, name=name, source='default')
        try:
            p = self.node.declare_parameter(name, default)
        except InvalidParameterTypeException as exc:
            raise ParamError(f"{self.fqn}: parameter '{name}' declared as "
                             f'{_params.describe_type(ptype)} (default {default!r}): {exc}',
                             name=name, source='rclpy override') from exc
        self.defaults[name] = default
        return self._wrap(p)

    def _wrap(self, p):
        value = _params._normalize(p.value)
        return Parameter(p.name, value, _params.type_of(value, name=p.name))

    def get_parameter(self, name):
        from rclpy.exceptions import ParameterNotDeclaredException

        try:
            return self._wrap(self.node.get_parameter(name))
        except ParameterNotDeclaredException as exc:
            raise ParamError(f"{self.fqn}: parameter '{name}' is not declared",
                             name=name) from exc

    def has_parameter(self, name):
        return self.node.has_parameter(name)

    def now_ns(self):
        return self.node.get_clock().now().nanoseconds

    def destroy(self):
        self.node.destroy_node()


# ========================================================================= NodeBase


class NodeBase:
    """Base of every node class of the stack; the same code runs on both runtimes.

    ``context``: an :class:`EmbeddedContext` (embedded runtime), an ``rclpy`` Context (rclpy
    runtime) or ``None`` (rclpy's default context; ``runtime='embedded'`` then uses
    :func:`get_default_context`).  ``args``: this node's own command-line arguments
    (``--ros-args ...``, rclpy's ``cli_args``).  ``parameter_overrides``: ``{name: value}``
    that override every params file and ``-p`` rule.  ``runtime`` forces 'embedded' or
    'rclpy'.
    """

    def __init__(self, node_name: str, *, namespace: Optional[str] = None, context=None,
                 args: Optional[List[str]] = None,
                 parameter_overrides: Optional[Dict[str, Any]] = None,
                 runtime: Optional[str] = None):
        if runtime is None:
            runtime = EMBEDDED if isinstance(context, EmbeddedContext) else RCLPY
        if runtime == EMBEDDED:
            if context is None:
                context = get_default_context()
            if not isinstance(context, EmbeddedContext):
                raise RosRuntimeError('the embedded runtime needs an EmbeddedContext')
            self._impl = _EmbeddedNode(node_name, namespace, context, args, parameter_overrides)
        elif runtime == RCLPY:
            if isinstance(context, EmbeddedContext):
                raise RosRuntimeError('an EmbeddedContext cannot run an rclpy node')
            self._impl = _RclpyNode(node_name, namespace, context, args, parameter_overrides)
        else:
            raise RosRuntimeError(f"unknown runtime {runtime!r}; expected 'rclpy' or 'embedded'")
        self._destroyed = False

    # -- identity -------------------------------------------------------------------
    @property
    def runtime(self) -> str:
        """'embedded' or 'rclpy'."""
        return self._impl.runtime

    @property
    def context(self):
        """The :class:`EmbeddedContext` (embedded) or ``None``."""
        return getattr(self._impl, 'ctx', None)

    @property
    def ros_node(self):
        """The underlying ``rclpy.node.Node`` (rclpy runtime) or ``None``."""
        return getattr(self._impl, 'node', None)

    def get_name(self) -> str:
        return self._impl.name

    def get_namespace(self) -> str:
        return self._impl.namespace

    def get_fully_qualified_name(self) -> str:
        return self._impl.fqn

    # -- topics -----------------------------------------------------------------------
    def create_publisher(self, msg_type_name: str, topic: str, qos_depth: QosLike = 10):
        """Publisher of ``msg_type_name`` (``'pkg/msg/Type'``) on ``topic``; ``qos_depth`` is a
        KEEP_LAST depth or a :class:`~biped_sim.ros.qos.QosProfile`.  ``.publish(msg)``."""
        return self._impl.create_publisher(msg_type_name, topic, qos_profile(qos_depth))

    def create_subscription(self, msg_type_name: str, topic: str,
                            callback: Callable[[Any], None], qos_depth: QosLike = 10,
                            *, raw: bool = False):
        """Subscription calling ``callback(msg)`` for each message delivered.  ``raw``
        (rclpy only): the callback gets the CDR bytes and the message info
        (``callback(data, info)``, ``info['source_timestamp']`` [ns])."""
        if raw:
            if self.runtime != RCLPY:
                raise RosRuntimeError('raw subscriptions exist on rclpy only')
            return self._impl.create_subscription(msg_type_name, topic, callback,
                                                  qos_profile(qos_depth), raw=True)
        return self._impl.create_subscription(msg_type_name, topic, callback,
                                              qos_profile(qos_depth))

    def make(self, msg_type_name: str, **fields):
        """A message of this node's runtime (see :func:`biped_sim.ros.messages.make`)."""
        return _messages.make(msg_type_name, self.runtime, **fields)

    def resolve_topic_name(self, topic: str) -> str:
        """Absolute name ``topic`` has for this node (embedded runtime)."""
        if self.runtime == RCLPY:
            return self.ros_node.resolve_topic_name(topic)
        return self._impl.resolve(topic)

    # -- parameters -----------------------------------------------------------------
    def declare_parameter(self, name: str, default) -> Parameter:
        """Declare ``name`` typed by ``default``; returns the effective :class:`Parameter`
        (``.value``): an override of another type is a :class:`~biped_sim.ros.ParamError`."""
        return self._impl.declare_parameter(name, default)

    def get_parameter(self, name: str) -> Parameter:
        """The declared parameter ``name`` (``.value``, ``.type_``)."""
        return self._impl.get_parameter(name)

    def has_parameter(self, name: str) -> bool:
        return self._impl.has_parameter(name)

    # -- time & logging -----------------------------------------------------------------
    def get_clock(self) -> _Clock:
        """Clock whose ``now()`` is the simulated time in integer ns (:class:`TimeNs`)."""
        return _Clock(self._impl.now_ns)

    def get_logger(self):
        return self._impl.logger

    # -- lifetime ---------------------------------------------------------------------
    def destroy_node(self):
        """Remove the node and its endpoints from the graph (idempotent)."""
        if not self._destroyed:
            self._destroyed = True
            self._impl.destroy()


# ========================================================================= run_node


def make_executor(context=None, *, events: bool = True):
    """The executor of a node process: rclpy's C++ ``EventsExecutor`` (rclpy 7.1,
    ``rclpy.experimental``) where it exists and ``events`` -- it dispatches a callback for a
    fraction of the Python ``SingleThreadedExecutor``'s cost, and the lockstep pays that cost
    several times per 0.2 ms period -- else the ``SingleThreadedExecutor`` (the recorder:
    the EventsExecutor of rclpy 7.1.6 fails on raw subscriptions with message info,
    ``SystemError: null argument to internal routine``)."""
    from rclpy.executors import SingleThreadedExecutor

    if not events:
        return SingleThreadedExecutor(context=context)
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:       # an rclpy without it
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def run_node(node_cls, args: Optional[List[str]] = None, **node_kwargs) -> int:
    """The conventional thin ``main()`` of one rclpy node process; returns an exit status
    (the node's ``exit_status`` where it has one, the plant's end of run).

    ``rclpy.init(args=args)``, ``node = node_cls(**node_kwargs)``, spin until Ctrl-C or
    SIGTERM (handled here: rclpy's own handler would shut the context down at once, before a
    recorder could take what is still in flight; a second one interrupts at once), an
    external shutdown (``ExternalShutdownException``) or the node's own
    ``rclpy.try_shutdown()``; then the node's ``drain()`` where it has one, then
    ``node.destroy_node()`` (a recorder finishes its bag there) and ``rclpy.try_shutdown()``.
    A node that cannot start (a bad parameter...) prints the error and returns 1.
    """
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from biped_sim.errors import BipedSimError

    stop = []

    def _interrupt(signum, frame):
        # a flag, not an exception: raised inside a callback it would be reported as the
        # callback's error; the loop below sees it within its 0.1 s wait.  A second signal
        # does interrupt.
        if stop:
            raise KeyboardInterrupt
        stop.append(signum)

    old = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        node = node_cls(runtime=RCLPY, **node_kwargs)
        executor = make_executor(events=getattr(node, 'events_executor', True))
        executor.add_node(node.ros_node)
        # a bounded wait, so that the Python signal handler runs within 0.1 s
        while rclpy.ok() and not stop and not getattr(node, 'done', False):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BipedSimError as exc:
        print(f'[{node_cls.__name__}] error: {exc}', file=sys.stderr, flush=True)
        status = 1
    except Exception:      # a bug: say where, and still finish (a recorder's bag)
        import traceback

        traceback.print_exc()
        status = 1
    finally:
        try:
            if node is not None:
                drain = getattr(node, 'drain', None)
                if drain is not None:
                    drain()
                status = status or int(getattr(node, 'exit_status', 0) or 0)
        except KeyboardInterrupt:   # a second Ctrl-C: finish the bag now
            pass
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
            for sig, h in old.items():
                signal.signal(sig, h)
    return status


__all__ = [
    'RCLPY', 'EMBEDDED', 'CLOCK_TOPIC', 'CLOCK_TYPE', 'TimeNs', 'Parameter',
    'NodeBase', 'EmbeddedContext', 'run_node', 'rclpy_importable', 'get_default_context', 'reset_default_context', 'expand_topic_name',
    'fully_qualified_name', 'normalize_namespace',
]
