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
See :mod:`vla_biped.ros.embedded`: an :class:`EmbeddedContext` is one ROS graph in one
process and one thread, its topics in-process channels, delivered in a reproducible order on
simulated time.

rclpy runtime
-------------
A thin adapter over ``rclpy.node.Node`` (composition: the rclpy node is ``node.ros_node``):
``create_publisher(get_message(type), topic, QoSProfile(depth=...))``,
``create_subscription(...)``, ``declare_parameter(name, value)``; the node is created with
``parameter_overrides=[Parameter('use_sim_time', Parameter.Type.BOOL, True)]`` so its clock
follows ``/clock`` (``False`` for the plant, the clock's source, and the recorder, which
times messages by their stamps: ``NodeBase(use_sim_time=False)``).  :func:`run_node` is the conventional thin ``main()``.  No timers are
offered on either runtime: lockstep is driven by message flow (the simulator node publishes
``/clock`` and state when it has stepped; the others react).
"""

from __future__ import annotations

import importlib.util
import sys
from typing import Any, Callable, Dict, List, Optional

from vla_biped.ros import ParamError, RosRuntimeError
from vla_biped.ros import messages as _messages
from vla_biped.ros import params as _params
from vla_biped.ros.qos import QosLike, qos_profile

# the embedded runtime and the types and names both runtimes share (importable from here,
# the node API's module, as before the split)
from .embedded import (CLOCK_TOPIC, CLOCK_TYPE, EMBEDDED, RCLPY, EmbeddedContext, Parameter, TimeNs, _Clock,  # noqa: F401
                       _EmbeddedNode, _Logger, expand_topic_name, fully_qualified_name, get_default_context,
                       normalize_namespace, reset_default_context)

# ----------------------------------------------------------------------- selection


def rclpy_importable() -> bool:
    """Whether ``rclpy`` can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec('rclpy') is not None
    except (ImportError, ValueError):
        return False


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
        # either way an override: it wins over the params file's `/**: use_sim_time`
        overrides.append(RclpyParameter('use_sim_time', RclpyParameter.Type.BOOL,
                                        bool(use_sim_time)))
        self.node = Node(node_name, context=context, cli_args=args, namespace=namespace,
                         parameter_overrides=overrides)
        self.name = self.node.get_name()
        self.namespace = self.node.get_namespace()
        self.fqn = self.node.get_fully_qualified_name()
        self.logger = self.node.get_logger()
        self.defaults: Dict[str, Any] = {}

    def create_publisher(self, type_name, topic, qos):
        from vla_biped.ros.qos import to_rclpy

        cls = _messages.message_class(type_name, RCLPY)
        pub = self.node.create_publisher(cls, topic, to_rclpy(qos))
        return _RclpyPublisher(pub, _messages.normalize_type_name(type_name), qos)

    def create_subscription(self, type_name, topic, callback, qos, raw=False):
        from vla_biped.ros.qos import to_rclpy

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
    'rclpy'.  ``use_sim_time`` (rclpy): the node's clock follows ``/clock`` (its
    TimeSource subscribes to it); False for a node that has no use for it -- the clock's
    own source, a recorder that times messages by their stamps (``ros2 bag record``
    without ``--use-sim-time``) -- so that every ``/clock`` costs one reader less.
    """

    def __init__(self, node_name: str, *, namespace: Optional[str] = None, context=None,
                 args: Optional[List[str]] = None,
                 parameter_overrides: Optional[Dict[str, Any]] = None,
                 runtime: Optional[str] = None, use_sim_time: bool = True):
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
            self._impl = _RclpyNode(node_name, namespace, context, args, parameter_overrides,
                                    use_sim_time=use_sim_time)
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
        KEEP_LAST depth or a :class:`~vla_biped.ros.qos.QosProfile`.  ``.publish(msg)``."""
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
        """A message of this node's runtime (see :func:`vla_biped.ros.messages.make`)."""
        return _messages.make(msg_type_name, self.runtime, **fields)

    def resolve_topic_name(self, topic: str) -> str:
        """Absolute name ``topic`` has for this node (embedded runtime)."""
        if self.runtime == RCLPY:
            return self.ros_node.resolve_topic_name(topic)
        return self._impl.resolve(topic)

    # -- parameters -----------------------------------------------------------------
    def declare_parameter(self, name: str, default) -> Parameter:
        """Declare ``name`` typed by ``default``; returns the effective :class:`Parameter`
        (``.value``): an override of another type is a :class:`~vla_biped.ros.ParamError`."""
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

    ``rclpy.init(args=args)``, ``node = node_cls(**node_kwargs)``, spin (the node's own
    ``spin_once(executor, timeout_sec)`` where it has one) until Ctrl-C or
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
        # a bounded wait, so that the Python signal handler runs within 0.1 s; a node with
        # its own ``spin_once(executor, timeout_sec)`` (the recorder: it takes what is
        # waiting in batches) is spun by that
        spin = getattr(node, 'spin_once', None)
        while rclpy.ok() and not stop and not getattr(node, 'done', False):
            if spin is not None:
                spin(executor, 0.1)
            else:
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
