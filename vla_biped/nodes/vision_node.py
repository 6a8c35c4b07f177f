"""The ``vision`` node: the head-pose measurement (``ros2 run vla_biped vision``).

``mode: ideal`` (the default, the paper's assumption that psi is "given directly"): the
measurement is the true pose of the head point that the plant publishes on
``/head_pose/ground_truth`` -- same stamp, same pose, zero covariance -- republished as
``geometry_msgs/PoseWithCovarianceStamped`` on ``/head_pose``, at the ground truth's rate
(the plant's ``ground_truth_decimation``, default 100 Hz).  The controller takes the same
pose from the state (``head_source: state``), so this node is off the lockstep's critical
path; ``head_source: vision`` waits for it instead (then ``ground_truth_decimation: 1``).

``mode: camera``: a simulated head camera looks at a known 3-D target and the pose is
recovered by model-based matching.  The camera sees the true head pose of every state: this
node takes ``/joint_states`` (the full state) and computes the pose of the head point
``psi_point`` with the plant's kinematics -- what the plant would publish as ground truth,
bit for bit -- at the camera's capture and release instants (:mod:`biped_vision.simulated`: pinhole camera,
``pixel_noise_px``, ``frame_rate_hz``, ``latency_s``, ``seed``, ``target``: ahead |
overhead).  Each good estimate is
published on ``/head_pose`` stamped with its **image** time (not the publish time), with the
estimator's covariance; a lost frame (target out of view, too few points, failed solve) is
reported on ``/head_pose/status`` (``frame_lost``) and not published.  The ground truth stays
on ``/head_pose/ground_truth``; both are recorded.  :attr:`VisionNode.vision` keeps the error
statistics (``summary.json`` ``vision``).
"""

from __future__ import annotations

import time

import numpy as np

from biped_sim.frames import matrix_from_quat, quat_from_matrix
from vla_biped.ros import ParamError
from vla_biped.ros.runtime import EMBEDDED, RCLPY, NodeBase, run_node
from vla_biped.ros.qos import QosProfile
from biped_vision.errors import VisionConfigError
from biped_vision.simulated import MODES, SimulatedVision, VisionSettings

from . import topics as T
from .handshake import steady_timer as _steady_timer, wait_for_parameter, writers_ready
from .wire import Wire


class VisionNode(NodeBase):
    """The vision node (see the module doc).  ``model``: the model (its sampling time sets
    the camera's clock grid) instead of loading the ``config`` parameter."""

    def __init__(self, *, model=None, node_name: str = 'vision', **kwargs):
        super().__init__(node_name, **kwargs)
        par = self.declare_parameter
        fqn = self.get_fully_qualified_name()
        self.mode = par('mode', 'ideal').value
        d = VisionSettings()
        settings = VisionSettings(
            mode=self.mode, pixel_noise_px=par('pixel_noise_px', d.pixel_noise_px).value,
            frame_rate_hz=par('frame_rate_hz', d.frame_rate_hz).value,
            latency_s=par('latency_s', d.latency_s).value, seed=par('seed', d.seed).value,
            target=par('target', d.target).value)
        if self.mode not in MODES:
            raise ParamError(f"{fqn}: parameter 'mode' must be one of {MODES}, got {self.mode!r}",
                             name='mode')
        self.vision = None
        self.psi_point = par('psi_point', '').value
        if settings.camera:
            if model is None:
                from .plant_node import model_for
                model = model_for(par('config', '').value)
            if not self.psi_point:
                self.psi_point = str(model.config.choice('psi_point'))
            if self.psi_point not in ('head_top', 'head_centre'):
                raise ParamError(f"{fqn}: parameter 'psi_point' must be head_top or "
                                 f"head_centre, got {self.psi_point!r}", name='psi_point')
            self.model = model
            from .plant_node import StateFrames

            self._frames = StateFrames(model, self.psi_point)
            self._next_call = 0
            try:
                self.vision = SimulatedVision(settings, dt_ns=int(model.config.sampling_time_ns))
            except VisionConfigError as exc:
                name = exc.field.split('.', 1)[1]
                raise ParamError(f"{fqn}: parameter '{name}': {exc}", name=name) from None
        self.settings = settings
        self.wire = Wire(self.runtime)
        out = T.topic('/head_pose')
        self._pub = self.create_publisher(out.type, out.name, T.writer_qos(out))
        st = T.topic('/head_pose/status')
        self._status = self.create_publisher(st.type, st.name, T.writer_qos(st))
        self.frames = 0
        self.wait_for = wait_for_parameter(self)
        self._gate_timeout = self.declare_parameter('startup_timeout_s', 30.0).value
        if self.runtime == RCLPY:
            # start handshake (vla_biped.nodes.handshake): subscribe to the plant only once
            # this node's writers are matched
            self._gate_t0 = time.monotonic()
            self._gate = _steady_timer(self.ros_node, 0.05, self._on_gate)
        else:
            self._subscribe()
        self.published = 0
        self._announced = False
        if self.runtime == EMBEDDED:
            ts = self.wire
            self._PoseCov = ts._PoseCov
            self._PoseCovStamped = ts._PoseCovStamped
            self._zero_cov = np.zeros(36)

    def _subscribe(self):
        if self.vision is not None and self._state_sub is None:
            js = T.topic('/joint_states')
            # every state: a capture or release instant missed would leave the controller
            # waiting for its answer (it waits for each image due); the lockstep bounds the
            # backlog to about a frame period
            qos = QosProfile(depth=T.WRITER_DEPTH, reliability=js.qos.reliability)
            self._state_sub = self.create_subscription(js.type, js.name, self._on_state, qos)
            if self.runtime == RCLPY:
                # the plant's handshake waits for this node's ground-truth subscription (the
                # table's), so that one comes once the state is matched: nothing is missed
                self._gate_t0 = time.monotonic()
                self._gate = _steady_timer(self.ros_node, 0.05, self._on_state_gate)
                return
        gt = T.topic('/head_pose/ground_truth')
        self.create_subscription(gt.type, gt.name, self._on_truth, gt.qos)

    _state_sub = None

    def _on_state_gate(self):
        if self._state_sub.get_publisher_count() > 0 or \
                time.monotonic() - self._gate_t0 > self._gate_timeout:
            self._gate.cancel()
            self.ros_node.destroy_timer(self._gate)
            self._subscribe()

    def _on_gate(self):
        writers = {'/head_pose': self._pub._pub, '/head_pose/status': self._status._pub}
        if writers_ready(self, writers, self.wait_for, self._gate_t0, self._gate_timeout):
            self._gate.cancel()
            self.ros_node.destroy_timer(self._gate)
            self.get_logger().info('head-pose writers matched: subscribing to the ground truth')
            self._subscribe()

    def _announce(self, t: int):
        vals = {'t_ns': t}
        # the policy is the controller's (estimate_policy), not the camera's
        vals.update({k: v for k, v in self.settings.as_dict().items() if k != 'policy'})
        self._status.publish(self.wire.diagnostic(0, 'vision_mode', self.mode, 'vision', vals))
        self._announced = True

    def _on_truth(self, msg):
        if self.vision is not None:
            return            # camera: the head pose comes from the state
        self.frames += 1
        st = msg.header.stamp
        t = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        if not self._announced:
            self._announce(t)
        if self.runtime == EMBEDDED:
            # messages are shared by reference and never mutated: the pose object is reused
            out = self._PoseCovStamped(header=msg.header,
                                       pose=self._PoseCov(pose=msg.pose,
                                                          covariance=self._zero_cov))
        else:
            p, o = msg.pose.position, msg.pose.orientation
            out = self.wire.pose_cov_stamped(t, msg.header.frame_id, (p.x, p.y, p.z),
                                             (o.x, o.y, o.z, o.w))
        self.published += 1
        self._pub.publish(out)

    def _on_state(self, msg):
        """Camera: the true head pose of the state at its stamp (the camera's instants)."""
        self.frames += 1
        st = msg.header.stamp
        t = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        if not self._announced:
            self._announce(t)
        if t < self._next_call:
            return
        p, quat = self._head_pose(msg)
        self._next_call = self.vision.next_call_ns(t)
        self._camera(t, p, matrix_from_quat(quat))

    def _head_pose(self, msg):
        """(position, quaternion) of the head point: the plant's ground truth, bit for bit
        (the same compiled kinematics on the same tree coordinates)."""
        from biped_sim.frames import point_world

        info, W = self._frames.of(msg.header.frame_id, msg.position)
        WR, Wp = self._frames.WR, self._frames.Wp
        head = point_world(WR, Wp, info.head_body, info.head_off, W)
        return head, quat_from_matrix(WR[info.head_body])

    def _camera(self, t: int, p, R):
        est = self.vision.update(t_ns=t, W_R_H=R, W_p_H=np.array((p[0], p[1], p[2])))
        if est is None:
            return
        if est.lost:
            self._status.publish(self.wire.diagnostic(
                1, 'frame_lost', est.reason, 'vision', {'t_ns': est.t_ns, 'n_points': est.n_points}))
            return
        self.published += 1
        self._pub.publish(self.wire.pose_cov_stamped(
            int(est.t_ns), 'world', est.W_p_H, quat_from_matrix(est.W_R_H),
            est.covariance))


def main(args=None):
    """``ros2 run vla_biped vision [--ros-args --params-file config/params.yaml]``."""
    return run_node(VisionNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
