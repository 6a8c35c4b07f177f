"""QoS profiles shared by both runtimes and by the bag recorder.

A :class:`QosProfile` holds the policies this stack uses (history, depth, reliability,
durability).  The node API takes either one or a plain ``int`` depth, which means
KEEP_LAST with that depth and otherwise the ROS 2 defaults (RELIABLE, VOLATILE), as
``rclpy`` does for ``create_publisher(..., 10)``.

* embedded runtime: only history/depth matter -- every subscription owns a bounded queue
  (KEEP_LAST ``depth``; KEEP_ALL unbounded) that drops its oldest message when full;
* rclpy: :func:`to_rclpy` builds ``rclpy.qos.QoSProfile(history=..., depth=..., ...)``
  (rclpy is imported there only);
* bags: :func:`to_rosbags` gives the ``rosbags.interfaces.Qos`` that the rosbag2 writer
  stores as an *offered* QoS profile, with the time policies left at RMW's
  ``RMW_DURATION_INFINITE`` ({sec: 9223372036, nsec: 854775807}) and liveliness AUTOMATIC, as
  rosbag2 Jazzy records them for a publisher with default QoS.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

from vla_biped.ros import RosRuntimeError

HISTORIES = ('keep_last', 'keep_all')
RELIABILITIES = ('reliable', 'best_effort')
DURABILITIES = ('volatile', 'transient_local')

#: ``RMW_DURATION_INFINITE`` as rosbag2 Jazzy writes it into metadata.
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807


@dataclass(frozen=True)
class QosProfile:
    """The QoS policies of one endpoint."""

    depth: int = 10
    history: str = 'keep_last'
    reliability: str = 'reliable'
    durability: str = 'volatile'

    def __post_init__(self):
        if self.history not in HISTORIES:
            raise RosRuntimeError(f'QoS history must be one of {HISTORIES}, got {self.history!r}')
        if self.reliability not in RELIABILITIES:
            raise RosRuntimeError(
                f'QoS reliability must be one of {RELIABILITIES}, got {self.reliability!r}')
        if self.durability not in DURABILITIES:
            raise RosRuntimeError(
                f'QoS durability must be one of {DURABILITIES}, got {self.durability!r}')
        if isinstance(self.depth, bool) or not isinstance(self.depth, int):
            raise RosRuntimeError(f'QoS depth must be an int, got {self.depth!r}')
        if self.history == 'keep_last' and self.depth < 1:
            raise RosRuntimeError(f'QoS depth must be >= 1 for keep_last, got {self.depth}')
        if self.depth < 0:
            raise RosRuntimeError(f'QoS depth must be >= 0, got {self.depth}')

    @property
    def queue_limit(self):
        """Bound of a subscription queue: ``depth`` for KEEP_LAST, ``None`` for KEEP_ALL."""
        return self.depth if self.history == 'keep_last' else None


QosLike = Union[int, QosProfile]

#: The QoS of ``/clock`` as rclpy Jazzy's TimeSource subscribes it
#: (rclpy/rclpy/time_source.py: ``QoSProfile(depth=1, reliability=BEST_EFFORT)``).
CLOCK_QOS = QosProfile(depth=1, reliability='best_effort')


def qos_profile(qos: QosLike) -> QosProfile:
    """``qos`` as a :class:`QosProfile` (an ``int`` is a KEEP_LAST depth)."""
    if isinstance(qos, QosProfile):
        return qos
    if isinstance(qos, bool) or not isinstance(qos, int):
        raise RosRuntimeError(f'QoS must be an int depth or a QosProfile, got {qos!r}')
    return QosProfile(depth=qos)


def to_rclpy(qos: QosLike):
    """The ``rclpy.qos.QoSProfile`` of ``qos`` (imports rclpy)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    p = qos_profile(qos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST if p.history == 'keep_last' else HistoryPolicy.KEEP_ALL,
        depth=p.depth,
        reliability=(ReliabilityPolicy.RELIABLE if p.reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.VOLATILE if p.durability == 'volatile'
                    else DurabilityPolicy.TRANSIENT_LOCAL),
    )


def to_rosbags(qos: QosLike):
    """The ``rosbags.interfaces.Qos`` (offered QoS profile of a bag topic) of ``qos``."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    p = qos_profile(qos)
    inf = QosTime(sec=INFINITE_SEC, nsec=INFINITE_NSEC)
    return Qos(
        history=QosHistory.KEEP_LAST if p.history == 'keep_last' else QosHistory.KEEP_ALL,
        depth=p.depth,
        reliability=(QosReliability.RELIABLE if p.reliability == 'reliable'
                     else QosReliability.BEST_EFFORT),
        durability=(QosDurability.VOLATILE if p.durability == 'volatile'
                    else QosDurability.TRANSIENT_LOCAL),
        deadline=inf,
        lifespan=inf,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=inf,
        avoid_ros_namespace_conventions=False,
    )


__all__ = ['QosProfile', 'QosLike', 'CLOCK_QOS', 'qos_profile', 'to_rclpy', 'to_rosbags']
