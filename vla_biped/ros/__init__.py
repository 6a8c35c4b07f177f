"""ROS 2 layer of the simulation: one node API on two runtimes.

The node classes of this package are written once against :class:`~vla_biped.ros.runtime.NodeBase`
and run on either

* **rclpy** -- a real ROS 2 Jazzy installation (``rclpy`` importable), or
* **embedded** -- every node in one process, topics as in-process channels, ROS 2 message
  types from the ``rosbags`` typestore (``Stores.ROS2_JAZZY``) and a deterministic
  lockstep executor on simulated time (see :class:`~vla_biped.ros.runtime.EmbeddedContext`).

A node runs embedded when it is given an ``EmbeddedContext`` (the in-process path of
``biped walk``), on rclpy otherwise (one process per node).  Importing this package (or the
embedded runtime) never imports rclpy.

Modules: ``runtime`` (nodes, contexts, executor, ``run_node``), ``params`` (ROS 2 parameter
files and ``--ros-args``), ``messages`` (message construction on both runtimes), ``qos``
(QoS profiles), ``recorder`` (rosbag2/MCAP recording and reading), ``cdr`` (walking CDR
messages: the JointState layout, for the nodes' raw decoders and the bag reader).

Every error raised here on purpose derives from :class:`RosRuntimeError`, itself a
:class:`biped_sim.errors.BipedSimError`.
"""

from biped_sim.errors import BipedSimError


class RosRuntimeError(BipedSimError):
    """Base class of the errors the ROS layer raises on purpose (bad graph use, deadlock...)."""


class ParamError(RosRuntimeError):
    """A parameter file, ``--ros-args`` rule, declaration or override is invalid.

    ``name`` is the parameter (or ``None`` for a file-level problem), ``source`` where the
    offending value came from (a file path with line, ``-p`` rule, or ``default``).
    """

    def __init__(self, message: str, *, name=None, source=None):
        self.name = name
        self.source = source
        super().__init__(message)


class TopicError(RosRuntimeError):
    """A topic name is invalid, or a topic is used with two different message types."""


class MessageError(RosRuntimeError):
    """A message type is unknown, or a message is built with bad fields."""


class RecorderError(RosRuntimeError):
    """A bag cannot be written or read as asked."""


__all__ = ['RosRuntimeError', 'ParamError', 'TopicError', 'MessageError', 'RecorderError']
