"""The start handshake of the node graph on rclpy: nothing is published before every reader
that must see it is matched.

DDS discovery is pairwise and takes a while, and a volatile writer drops what it publishes
before a reader is matched -- the first periods of a run would be lost by the recorder (and
by the controller, whose missing command would then time out).  So each node that
publishes to another holds back until its writers are ready:

* a writer is ready when every node named in the ``wait_for`` parameter that the topic table
  lists as a subscriber of its topic has a subscription on it in the graph
  (``get_subscriptions_info_by_topic``), and every subscription the graph shows on it is
  matched by this writer (``get_subscription_count``);
* the controller and the vision node subscribe to the plant's topics only once their own
  writers are ready (and, the controller, once its compiled kernels are loaded), so when the
  plant sees those subscriptions matched the whole chain is ready: the plant starts t = 0
  only then, and the first period is as deterministic as the rest.
"""

from __future__ import annotations

from typing import Dict, Iterable, List, Sequence, Tuple

from . import topics as T

#: the nodes the handshake waits for unless ``wait_for`` says otherwise
DEFAULT_WAIT_FOR: Tuple[str, ...] = ('controller', 'vision', 'recorder')
#: nodes that may be named in ``wait_for`` (the recorder subscribes to every topic)
WAITABLE: Tuple[str, ...] = ('plant', 'controller', 'vision', 'recorder')


def expected_readers(topic: str, wait_for: Iterable[str]) -> Tuple[str, ...]:
    """The nodes of ``wait_for`` that must have a subscription on ``topic`` before it is
    published (the table's subscribers; the recorder records every topic; a batch topic,
    ``topics.batch_topic``, has the recorder only -- :func:`pending` asks it on either one
    of a lockstep topic and its batch, as ``recorder:lockstep_batches`` has it)."""
    if topic.startswith(T.BATCH_PREFIX + '/'):
        return tuple(n for n in wait_for if n == 'recorder')
    t = T.topic(topic)
    subs = set(WAITABLE) if t.subscribers == ('*',) else set(t.subscribers)
    subs.add('recorder')
    return tuple(n for n in wait_for if n in subs)


def _lockstep_pair(topic: str):
    """The other one of (batched topic, its batch topic), or None."""
    for name in T.BATCHED_TOPICS:
        bt = T.batch_topic(name)
        if topic == name:
            return bt
        if topic == bt:
            return name
    return None


def pending(ros_node, writers: Dict[str, object], wait_for: Sequence[str]) -> List[str]:
    """What the ``writers`` (``{topic: rclpy publisher}``) of ``ros_node`` still wait for:
    one line per topic that is not ready (empty: ready)."""
    out = []
    for topic, pub in writers.items():
        want = expected_readers(topic, wait_for)
        infos = ros_node.get_subscriptions_info_by_topic(topic)
        have = {i.node_name for i in infos}
        pair = _lockstep_pair(topic)
        if pair is not None and 'recorder' in want and 'recorder' not in have:
            # the recorder reads a lockstep topic or its batch: on the other one, it is not
            # waited for here (that writer, matched, is)
            other = {i.node_name for i in ros_node.get_subscriptions_info_by_topic(pair)}
            if 'recorder' in other:
                want = tuple(n for n in want if n != 'recorder')
        missing = [n for n in want if n not in have]
        matched = pub.get_subscription_count()
        if missing or matched < len(infos):
            out.append(f'{topic}: waiting for {missing or "matching"} '
                       f'({matched} of {len(infos)} subscriptions matched)')
    return out


def steady_timer(ros_node, period_s: float, callback):
    """A timer on the steady clock: a node's own clock is simulated time, which stands
    still until the plant starts."""
    from rclpy.clock import Clock, ClockType

    return ros_node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def wait_for_parameter(node) -> List[str]:
    """The validated ``wait_for`` parameter of a node (string array; ``[none]``: start
    without waiting)."""
    from vla_biped.ros import ParamError

    names = list(node.declare_parameter('wait_for', list(DEFAULT_WAIT_FOR)).value)
    if names == ['none']:     # a ROS parameter cannot be an empty (untyped) array
        return []
    bad = [n for n in names if n not in WAITABLE]
    if bad:
        raise ParamError(f"{node.get_fully_qualified_name()}: parameter 'wait_for' names "
                         f'unknown node(s) {bad}; known: {list(WAITABLE)}', name='wait_for')
    return names


__all__ = ['DEFAULT_WAIT_FOR', 'WAITABLE', 'expected_readers', 'pending', 'steady_timer',
           'wait_for_parameter']


def writers_ready(node, writers: Dict[str, object], wait_for: Sequence[str], t0: float, timeout: float) -> bool:
    """True once the ``writers`` of ``node`` (a node class with ``ros_node`` and
    ``get_logger``) are matched by every subscriber they wait for, or ``timeout`` [s] after
    ``t0`` (time.monotonic) with a warning naming what is missing."""
    import time

    waiting = pending(node.ros_node, writers, wait_for)
    if waiting and time.monotonic() - t0 > timeout:
        node.get_logger().warning(f'subscribing after {timeout:g} s without a complete graph: ' + '; '.join(waiting))
        waiting = []
    return not waiting
