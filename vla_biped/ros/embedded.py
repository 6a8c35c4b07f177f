"""The embedded runtime: every node of the graph in one process, in lockstep on simulated time.

The node API is :class:`vla_biped.ros.runtime.NodeBase`; a node given an
:class:`EmbeddedContext` as ``context`` runs here (the in-process graph of ``biped walk``),
any other one on rclpy.  This module never imports rclpy.  It also holds what both runtimes
share: the simulated-time types and ROS 2 name rules.

An :class:`EmbeddedContext` is one ROS graph in one process and one thread:

* topics are in-process channels (name, message type, endpoints); a topic has one type,
  and using it with another is a :class:`~vla_biped.ros.TopicError` (ROS 2 would let the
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
  ``use_sim_time`` before ``/clock``.  The owner of simulated time may also move it between
  two (decimated) ``/clock`` messages with :meth:`EmbeddedContext.set_time` (the plant, at
  each state it publishes: what the recorder reconstructs on rclpy from the state's
  stamp).  Every node has ``use_sim_time`` declared ``True``;
* taps (:meth:`EmbeddedContext.add_tap`) see every published message with the sim time of
  its publication -- the bag recorder uses them.
"""

from __future__ import annotations

import bisect
import collections
import logging
import re
import sys
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterable, List, Optional

from vla_biped.ros import ParamError, RosRuntimeError, TopicError
from vla_biped.ros import messages as _messages
from vla_biped.ros import params as _params
from vla_biped.ros.qos import CLOCK_QOS, QosProfile

RCLPY = 'rclpy'
EMBEDDED = 'embedded'
CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
_BUILTIN_TOPICS = {'/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
                   '/rosout': 'rcl_interfaces/msg/Log'}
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

    def set_time(self, t_ns: int):
        """Move simulated time to ``t_ns`` without a ``/clock`` message (the time owner's
        state of ``t_ns`` is going out: taps log at it from now on)."""
        self._now_ns = t_ns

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

        A :class:`~vla_biped.ros.RosRuntimeError` if nothing is left to deliver while the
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
