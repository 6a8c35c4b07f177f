"""The ``vision`` node: the head-pose measurement (``ros2 run vla_biped vision``).

``mode: ideal`` (the default, the paper's assumption that psi is "given directly"): the
measurement is the true pose of the head point that the plant publishes on
``/head_pose/ground_truth`` -- same stamp, same pose, zero covariance -- republished as
``geometry_msgs/PoseWithCovarianceStamped`` on ``/head_pose``, which the controller uses.
The camera-based estimator of :mod:`biped_vision` (pinhole camera, target, model-based
matching, noise, frame rate and latency) plugs in here as further modes (issue 7); any
other ``mode`` is refused with a :class:`~biped_sim.ros.ParamError` for now.
"""

from __future__ import annotations

import numpy as np

from biped_sim.ros import ParamError
from biped_sim.ros.runtime import EMBEDDED, NodeBase, run_node

from . import topics as T
from .wire import Wire

MODES = ('ideal',)


class VisionNode(NodeBase):
    """The vision node (see the module doc)."""

    def __init__(self, *, node_name: str = 'vision', **kwargs):
        super().__init__(node_name, **kwargs)
        self.mode = self.declare_parameter('mode', 'ideal').value
        if self.mode not in MODES:
            raise ParamError(f"{self.get_fully_qualified_name()}: parameter 'mode' must be one of "
                             f'{MODES} (camera-based estimation is not available yet), got '
                             f'{self.mode!r}', name='mode')
        self.wire = Wire(self.runtime)
        out = T.topic('/head_pose')
        self._pub = self.create_publisher(out.type, out.name, out.qos)
        gt = T.topic('/head_pose/ground_truth')
        self.create_subscription(gt.type, gt.name, self._on_truth, gt.qos)
        self.frames = 0
        if self.runtime == EMBEDDED:
            ts = self.wire
            self._PoseCov = ts._PoseCov
            self._PoseCovStamped = ts._PoseCovStamped
            self._zero_cov = np.zeros(36)

    def _on_truth(self, msg):
        self.frames += 1
        if self.runtime == EMBEDDED:
            # messages are shared by reference and never mutated: the pose object is reused
            out = self._PoseCovStamped(header=msg.header,
                                       pose=self._PoseCov(pose=msg.pose,
                                                          covariance=self._zero_cov))
        else:
            p, o = msg.pose.position, msg.pose.orientation
            st = msg.header.stamp
            out = self.wire.pose_cov_stamped(int(st.sec) * 1_000_000_000 + int(st.nanosec),
                                             msg.header.frame_id, (p.x, p.y, p.z),
                                             (o.x, o.y, o.z, o.w))
        self._pub.publish(out)


def main(args=None):
    """``ros2 run vla_biped vision [--ros-args --params-file config/params.yaml]``."""
    return run_node(VisionNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
