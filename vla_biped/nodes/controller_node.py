"""The ``controller`` node: Visual Lifting + feedforward (``ros2 run vla_biped controller``).

A thin adapter over the controller core of the in-process loop
(:class:`biped_control.core.ControllerCore`: Eq. 24's torque, psi's reference slide, the
camera feedback), called with exactly the inputs ``biped_control.loop.ClosedLoop`` gives it,
rebuilt from the topics:

* q (tree order, 18): the 16 anatomical angles of ``/joint_states`` (tree angle = sign *
  anatomical angle -- exact in float64) and y1, q1 from its virtual joints
  (``SUPPORT_JOINT_NAMES``, after the 16), which also give ``W_p_root`` (exact copies of the
  plant's floats); its frame_id (``left_toe`` ...) names the support-rooted tree;
* free floating (the free foot has no contact): from ``/gait/mode`` (free part ``air``);
* psi's reference slide (t2, W_start): restarted at every support exchange from the
  pre-exchange state of ``/gait/exchange_state`` (``ControllerCore.on_exchange`` with the
  tree of that state, at the time of the period in progress); at the first state: the
  reference of the initial state (``ControllerCore.start``);
* the head point: ``head_source: state`` (the default; ideal vision, the paper's head pose
  "given directly"): the compiled function's true head point of the state, so the vision
  node is off the critical path (its ``/head_pose`` is the same pose, recorded for users).
  From the vision node's ``/head_pose``: ``head_source: vision`` (ideal vision, the
  measurement of the same stamp is awaited -- the plant must then publish the ground truth
  every control period, ``ground_truth_decimation: 1``); the compiled function computes the
  true head point from the state; with ideal vision the measurement is bit-identical to it
  and the torque is used as is; a different measurement adds the exact Visual Lifting term
  of the difference, J_h^T K_p (head_state - head_measured) (world-parallel axes; for
  head-fixed axes rotated by the head orientation of the state model).
  ``head_source: estimate`` (camera vision): the newest estimate is used, with the
  dead-reckoned support point and without the slip, as
  :class:`biped_control.head_feedback.HeadFeedback` describes (``estimate_policy`` hold |
  predict), through the same ``ControllerCore`` as the in-process loop
  (``ClosedLoop(vision=...)``).  As there, an estimate counts from the period after its
  release; the vision node is off the lockstep, so before commanding a state the controller
  waits until every image released before it is answered (an estimate on ``/head_pose`` or a
  ``frame_lost`` on ``/head_pose/status``; the camera's schedule from the ``vision_mode``
  report, which it waits for at the first state): over DDS the run is the embedded one.

It answers every ``/joint_states`` (with ``head_source: vision`` the ``/head_pose`` of
the same stamp too) that falls on a control instant with one ``/effort_controller/commands``
message (16 efforts in ``/joint_states`` order), and stays silent after the plant's
``run_end``.  Parameters: every field of :class:`biped_control.params.ControlParams`
(defaults: the paper case ``case`` of the model config), ``control_period`` (shared with the
plant) and ``head_source`` (``state``, ``vision`` or ``estimate``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from biped_control.compiled import REF_KINDS, tree_points
from biped_control.core import ControllerCore
from biped_control.errors import ControlError
from biped_control.params import ControlParams, control_params
from biped_sim import kernel as K
from biped_sim.frames import point_world
from biped_sim.model import Model
from vla_biped.ros import ParamError
from vla_biped.ros.runtime import RCLPY, NodeBase, run_node
from biped_sim.tree import Root

from . import topics as T
from .handshake import steady_timer as _steady_timer, wait_for_parameter, writers_ready
from .controller_period import ControllerArgs, controller_period
from .plant_node import control_steps, model_for, state_coordinates
from .wire import BatchWriter, JointStateDecoder, Wire, float64_array_cdr

SIGNS = ('t2', 't3', 't5', 't6', 't7', 'w8')
HEAD_SOURCES = ('vision', 'estimate', 'state')
ESTIMATE_POLICIES = ('hold', 'predict')
_CMD_DIMS = [('joints', len(T.JOINT_NAMES), len(T.JOINT_NAMES))]


def control_overrides(params: ControlParams) -> Dict[str, object]:
    """ROS parameter values of the controller node that make it run ``params`` exactly."""
    out: Dict[str, object] = {
        'case': 0, 'kpz': float(params.kp[2]), 'd': float(params.d),
        'kp_x': float(params.kp[0]), 'kp_y': float(params.kp[1]),
        'psi_desired': [float(v) for v in params.psi_desired],
        'psi_point': params.psi_point, 'psi_reference': params.psi_reference,
        'psi_offset': float(params.psi_offset), 'psi_axes': params.psi_axes,
        'slide_time': float(params.slide_time),
    }
    for k, v in params.ff.items():
        out[f'feedforward.{k}'] = float(v)
    for s in SIGNS:
        out[f'sign_{s}'] = int(getattr(params, f'sign_{s}'))
    return out


@dataclass
class _Tree:
    root: Root
    kt: object
    perm: np.ndarray
    sgn: np.ndarray
    tree: object
    head_body: np.int64
    head_off: np.ndarray
    ref_off: np.ndarray


class ControllerNode(NodeBase):
    """The controller node (see the module doc).  ``model``: use this model instead of
    loading the ``config`` parameter (embedded graph)."""

    def __init__(self, *, model: Optional[Model] = None, node_name: str = 'controller',
                 **kwargs):
        super().__init__(node_name, **kwargs)
        par = self.declare_parameter
        config = par('config', '').value
        self.model = model if model is not None else model_for(config)
        cfg = self.model.config
        self.dt_ns = int(cfg.sampling_time_ns)
        self.params = self._declare_control_params(cfg)
        m = control_steps(self, par('control_period', self.dt_ns / 1e9).value, self.dt_ns)
        self.control_period_ns = m * self.dt_ns
        self.head_source = par('head_source', 'state').value
        if self.head_source not in HEAD_SOURCES:
            raise ParamError(f"{self.get_fully_qualified_name()}: parameter 'head_source' must be "
                             f'one of {HEAD_SOURCES}, got {self.head_source!r}', name='head_source')
        self.estimate_policy = par('estimate_policy', 'hold').value
        if self.estimate_policy not in ESTIMATE_POLICIES:
            raise ParamError(f"{self.get_fully_qualified_name()}: parameter 'estimate_policy' must "
                             f'be one of {ESTIMATE_POLICIES}, got {self.estimate_policy!r}',
                             name='estimate_policy')
        self._frame: Optional[str] = None
        n = self.model.tree().n
        # the feedback (head_source estimate) is made at the first state
        self.core = ControllerCore(self.params, n=n)
        self._q = np.zeros(n)
        self._trees: Dict[Root, _Tree] = {}
        self._args: Dict[str, ControllerArgs] = {}      # by support pivot frame
        self._by_frame: Dict[str, _Tree] = {}
        self._cur: Optional[_Tree] = None
        self._initialized = False
        self._js = self._head = None
        self._t_state: Optional[int] = None  # stamp of the latest /joint_states
        self._last_cmd_t: Optional[int] = None
        # head_source estimate: the camera's schedule from the vision node's vision_mode
        # report, (frame period, first release) [ns] or IDEAL; the captures answered (an
        # estimate or a frame_lost report each); the estimates not yet applied, by release
        self._vision_schedule = None
        self._answered = 0
        self._estimates: list = []
        self._free_floating = False
        self.finished = False
        self.commands = 0
        self.vision_corrections = 0
        self.wait_for = wait_for_parameter(self)
        self._gate_timeout = self.declare_parameter('startup_timeout_s', 30.0).value
        self.wire = Wire(self.runtime)
        cmd = T.topic(T.COMMAND_TOPIC)
        self._pub = self.create_publisher(cmd.type, cmd.name, T.writer_qos(cmd))
        self._batch = None
        self.subscribed = False
        if self.runtime == RCLPY:
            # the commands for the recorder, in batches (topics.LOCKSTEP_TOPICS)
            self._batch = BatchWriter(self.create_publisher(
                T.BATCH_TYPE, T.batch_topic(T.COMMAND_TOPIC), T.BATCH_QOS), T.BATCH_EVERY)
            # the start handshake (vla_biped.nodes.handshake): compiled code loaded and the
            # command writer matched before the plant can see this node subscribed
            self._warm_up()
            self._gate_t0 = time.monotonic()
            self._gate = _steady_timer(self.ros_node, 0.05, self._on_gate)
        else:
            self._subscribe()

    def _subscribe(self):
        subs = {'/gait/events': self._on_event, '/gait/mode': self._on_mode,
                '/gait/exchange_state': self._on_exchange_state, '/head_pose': self._on_head,
                '/head_pose/status': self._on_vision_status, '/joint_states': self._on_joint_states}
        if self.head_source == 'state':
            # the head point comes from the state; the subscriptions stay (ignored), so that the
            # vision node's start handshake finds the reader the topic table names
            subs['/head_pose'] = subs['/head_pose/status'] = _ignore
        elif self.head_source == 'vision':
            subs['/head_pose/status'] = _ignore
        for t in T.subscribed_by('controller'):
            if t.name == '/joint_states' and self.runtime == RCLPY:
                # the state as CDR, decoded by wire.JointStateDecoder (no rclpy message)
                self._decode_state = JointStateDecoder()
                self.create_subscription(t.type, t.name, self._on_state_cdr, t.qos, raw=True)
                continue
            # an ignored topic is taken as CDR (rclpy: no message is built of it)
            self.create_subscription(t.type, t.name, subs[t.name], t.qos,
                                     raw=subs[t.name] is _ignore and self.runtime == RCLPY)
        self.subscribed = True

    def _on_gate(self):
        writers = {T.COMMAND_TOPIC: self._pub._pub, self._batch.pub.topic_name: self._batch.pub._pub}
        if writers_ready(self, writers, self.wait_for, self._gate_t0,
                         self._gate_timeout):
            self._gate.cancel()
            self.ros_node.destroy_timer(self._gate)
            self.get_logger().info('compiled code loaded, command writer matched: subscribing to the state')
            self._subscribe()

    @property
    def feedback(self):
        """The camera feedback (head_source estimate, from the first state on), or None."""
        return self.core.feedback

    def _warm_up(self):
        """Call every compiled function of a command once (on scratch data), so that a
        cold JIT cache costs start-up time instead of the first period."""
        root = self.model.tree().root
        tr = self._tree(root.side, root.pivot)
        n = tr.tree.n
        q, W = np.zeros(n), np.zeros(3)
        cores = [ControllerCore(self.params, n=n)]
        if self.head_source == 'estimate':
            cores.append(ControllerCore(self.params, n=n, feedback=ControllerCore.initial_feedback(
                policy=self.estimate_policy, q=q, W_p_root=W)))
        for core in cores:
            core.start(tr.kt, q, W, ref_off=tr.ref_off)
            core.on_exchange(tr.kt, q, W, t_ns=0, t_exchange_ns=0, ref_off=tr.ref_off)
            core.torque(tr.kt, q, W, t_ns=0, support_right=False, free_floating=False,
                        head_body=tr.head_body, head_off=tr.head_off, ref_off=tr.ref_off)
        if self.head_source == 'state':
            a = self._controller_args(tr)._replace(ctl=np.zeros(4), q=np.zeros(n), tau=np.zeros(n))
            controller_period(a, np.zeros(len(T.STATE_JOINT_NAMES)), 0.0, False)

    # ---------------------------------------------------------------- parameters
    def _declare_control_params(self, cfg) -> ControlParams:
        par = self.declare_parameter
        fqn = self.get_fully_qualified_name()
        case = par('case', 4).value
        kpz = par('kpz', -1.0).value
        d = par('d', -1.0).value
        try:
            base = control_params(cfg, case=case if case else None,
                                  kpz=kpz if kpz >= 0 else None, d=d if d >= 0 else None)
        except ControlError as exc:
            name = 'case' if case and case not in cfg.cases else ('kpz' if kpz < 0 else 'd')
            raise ParamError(f"{fqn}: parameters 'case'/'kpz'/'d': {exc} (case 0 = explicit "
                             'gains: give kpz and d >= 0)', name=name) from None
        kp_x = par('kp_x', float(base.kp[0])).value
        kp_y = par('kp_y', float(base.kp[1])).value
        psi_desired = par('psi_desired', [float(v) for v in base.psi_desired]).value
        if len(psi_desired) != 3:
            raise ParamError(f"{fqn}: parameter 'psi_desired' needs 3 values [m], got "
                             f'{psi_desired!r}', name='psi_desired')
        ff = {k: par(f'feedforward.{k}', float(v)).value for k, v in base.ff.items()}
        signs = {}
        for s in SIGNS:
            v = par(f'sign_{s}', int(getattr(base, f'sign_{s}'))).value
            if v not in (-1, 1):
                raise ParamError(f"{fqn}: parameter 'sign_{s}' must be 1 or -1, got {v!r}",
                                 name=f'sign_{s}')
            signs[f'sign_{s}'] = v
        choices = {'psi_point': ('head_top', 'head_centre'), 'psi_reference': REF_KINDS,
                   'psi_axes': ('world_parallel', 'head_fixed')}
        strs = {}
        for name, allowed in choices.items():
            v = par(name, getattr(base, name)).value
            if v not in allowed:
                raise ParamError(f"{fqn}: parameter '{name}' must be one of {tuple(allowed)}, "
                                 f'got {v!r}', name=name)
            strs[name] = v
        psi_offset = par('psi_offset', float(base.psi_offset)).value
        slide_time = par('slide_time', float(base.slide_time)).value
        for name, v in (('kp_x', kp_x), ('kp_y', kp_y), ('slide_time', slide_time)):
            if not (math.isfinite(v) and v >= 0):
                raise ParamError(f"{fqn}: parameter '{name}' must be finite and >= 0, got {v!r}",
                                 name=name)
        return ControlParams(kp=(kp_x, kp_y, base.kp[2]), d=base.d,
                             psi_desired=tuple(psi_desired), ff=ff, psi_offset=psi_offset,
                             slide_time=slide_time, **signs, **strs)

    # ---------------------------------------------------------------- trees
    def _tree(self, side: str, pivot: str) -> _Tree:
        root = Root(side, pivot)
        tr = self._trees.get(root)
        if tr is None:
            tree = self.model.tree(root)
            hb, hoff, roff = tree_points(tree, self.params)
            perm = np.array([tree.joint_names.index(n) for n in T.JOINT_NAMES], dtype=np.int64)
            tr = self._trees[root] = _Tree(root, K.pack(tree), perm,
                                           np.asarray(tree.sign, dtype=float)[perm], tree,
                                           np.int64(hb), hoff, roff)
        return tr

    # ---------------------------------------------------------------- callbacks
    def _on_event(self, msg):
        if msg.name == 'run_end':
            self.finished = True
            if self._batch is not None:
                self._batch.flush()

    def drain(self, timeout_s: float = 2.0):
        """rclpy, at the end of the process: the last batch of commands sent, and every
        message delivered to the matched readers before the writers go."""
        from rclpy.duration import Duration

        self._batch.flush()
        for pub in (self._pub, self._batch.pub):
            pub._pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def _on_mode(self, msg):
        self._free_floating = msg.data.partition('/')[2] == 'air'

    def _on_exchange_state(self, msg):
        side, pivot = T.parse_frame(msg.header.frame_id)
        tr = self._tree(side, pivot)
        q = np.zeros(tr.tree.n)
        W = state_coordinates(msg.position, tr.perm, tr.sgn, q)
        t_ref = self._t_state if self._t_state is not None else _stamp(msg)
        # the reference offset is the current tree's (the old support's)
        self.core.on_exchange(tr.kt, q, W, t_ns=t_ref, t_exchange_ns=_stamp(msg),
                              ref_off=(self._cur or tr).ref_off)

    def _on_head(self, msg):
        self._head = msg
        if self.head_source == 'estimate':
            # applied from the period after its release on, as the in-process loop does
            # (_due_estimates), whenever it arrives
            p = msg.pose.pose.position
            self._estimates.append((_stamp(msg), (p.x, p.y, p.z)))
            self._answered += 1
        self._try()

    def _on_vision_status(self, msg):
        """head_source estimate: the vision node's reports (``/head_pose/status``)."""
        vals = {kv.key: kv.value for kv in msg.values}
        if msg.name == 'vision_mode':
            if msg.message != 'camera':
                self._vision_schedule = IDEAL
            else:
                from biped_vision.simulated import frame_period_ns, release_ns

                frame_ns = frame_period_ns(float(vals['frame_rate_hz']), dt_ns=self.dt_ns)
                first = release_ns(0, latency_ns=int(round(float(vals['latency_s']) * 1e9)),
                                   dt_ns=self.dt_ns)
                self._vision_schedule = (frame_ns, first)
        elif msg.name == 'frame_lost':
            self._answered += 1
        self._try()

    def _due_estimates(self, t: int) -> bool:
        """head_source estimate, before the command of the state at ``t``: True once the
        vision node has answered every image released at or before the previous period
        (its capture k * frame period is released at k * frame period + first release),
        those estimates applied in order; False to wait (rclpy: the vision node is off the
        lockstep, and its answers may come after the state they are due for).  The schedule
        comes first: the vision node reports it at the first state."""
        sch = self._vision_schedule
        if sch is None:
            return False
        if sch is not IDEAL:
            frame_ns, first = sch
            last = t - self.dt_ns - first
            if self._answered < (last // frame_ns + 1 if last >= 0 else 0):
                return False
        fb = self.feedback
        if self._estimates and fb is not None:
            keep = []
            for t_c, p in sorted(self._estimates):
                if sch is IDEAL or t_c + sch[1] <= t - self.dt_ns:
                    fb.on_estimate(t_c, p)
                else:
                    keep.append((t_c, p))
            self._estimates = keep
        return True

    def _on_joint_states(self, msg):
        self._js = msg
        self._t_state = _stamp(msg)
        self._try()

    def _on_state_cdr(self, cdr: bytes):
        """rclpy: a ``/joint_states`` as CDR.  On the fast path (``_fast``: ideal vision, a
        command every period, the first command made, the same support frame) what
        :meth:`_on_joint_states`, :meth:`_try`, :meth:`_command` and
        :meth:`_publish_command` do of it, in less Python: the same command, the same CDR."""
        js = self._decode_state(cdr)
        st = js.header.stamp
        t = st.sec * 1_000_000_000 + st.nanosec
        fast = self._fast
        if fast is None or js.header.frame_id != fast[0] or self.finished or t == self._last_cmd_t:
            self._on_joint_states(js)
            return
        self._js, self._t_state, self._last_cmd_t = js, t, t
        self._cur = fast[1]
        a = fast[2]
        controller_period(a, np.array(js.position, dtype=np.float64), t * 1e-9,
                          self._free_floating)
        self._publish_cdr(t, fast[3] + a.cmd.tobytes())   # float64_array_cdr(a.cmd, _CMD_DIMS)

    #: the fast path's (frame id, tree, ControllerArgs, command CDR up to the data), or None
    _fast = None

    # ---------------------------------------------------------------- control
    def _try(self):
        js, head = self._js, self._head
        if self.finished or js is None:
            return
        t = self._t_state
        if t == self._last_cmd_t:
            return
        if self.head_source == 'vision' and (head is None or _stamp(head) != t):
            return
        if t % self.control_period_ns != 0:
            return
        if self.head_source == 'estimate' and not self._due_estimates(t):
            return
        self._last_cmd_t = t
        self._command(t, js, head)

    def _command(self, t: int, js, head):
        frame = js.header.frame_id
        tr = self._by_frame.get(frame)
        if tr is None:
            tr = self._by_frame[frame] = self._tree(*T.parse_frame(frame))
        if self._initialized and self.head_source == 'state':
            self._cur = tr
            # coordinates, torque and command in one compiled call (controller_period)
            a = self._args.get(frame)
            if a is None:
                a = self._args[frame] = self._controller_args(tr)
            controller_period(a, np.array(js.position, dtype=np.float64), t * 1e-9,
                              self._free_floating)
            self._publish_command(t, a.cmd)
            if self.runtime == RCLPY and self.control_period_ns == self.dt_ns:
                # the next states of this frame take the fast path (_on_state_cdr)
                prefix = float64_array_cdr(np.zeros(len(a.cmd)), _CMD_DIMS)[:-8 * len(a.cmd)]
                self._fast = (frame, tr, a, prefix)
            return
        side = tr.root.side
        q = self._q
        W = state_coordinates(js.position, tr.perm, tr.sgn, q)
        core = self.core
        if self.head_source == 'estimate':
            self._estimate_state(tr, frame, q, W)
        if not self._initialized:
            self._cur = tr
            core.start(tr.kt, q, W, ref_off=tr.ref_off)
            self._initialized = True
        self._cur = tr
        tau = core.torque(tr.kt, q, W, t_ns=t, support_right=side == 'right',
                          free_floating=self._free_floating, head_body=tr.head_body,
                          head_off=tr.head_off, ref_off=tr.ref_off)
        if self.head_source == 'vision':
            p = head.pose.pose.position
            measured = (p.x, p.y, p.z)
            true = point_world(core.WR, core.Wp, int(tr.head_body), tr.head_off, W)
            if measured != true:
                self._vision_correction(tr, q, W, np.subtract(true, measured), tau)
        self._publish_command(t, tr.sgn * tau[tr.perm])

    def _publish_command(self, t: int, cmd: np.ndarray):
        if self.runtime == RCLPY:      # the CDR itself (wire.float64_array_cdr)
            self._publish_cdr(t, float64_array_cdr(cmd, _CMD_DIMS))
        else:
            self.commands += 1
            # embedded messages share their arrays: each command its own
            self._pub.publish(self.wire.float64_array(cmd.copy(), _CMD_DIMS))

    def _publish_cdr(self, t: int, cdr: bytes):
        """rclpy: publish the command CDR ``cdr`` for the state ``t`` [ns] (and batch it for
        the recorder)."""
        self.commands += 1
        self._pub.publish(cdr)
        self._batch.add(t, cdr)

    def _controller_args(self, tr: _Tree) -> ControllerArgs:
        """The :class:`ControllerArgs` of the tree ``tr`` (ideal vision: ``core`` without
        feedback)."""
        core = self.core
        return ControllerArgs(kt=tr.kt, perm=tr.perm, sgn=tr.sgn, head_body=np.int64(tr.head_body),
                              head_off=tr.head_off, ref_off=tr.ref_off,
                              support_right=tr.root.side == 'right', ctl=core.ctl, p=core.p,
                              iv=core.iv, ws=core.ws, WR=core.WR, Wp=core.Wp, row=core.row,
                              tau=core.tau, q=self._q, W=np.zeros(3),
                              cmd=np.zeros(len(T.JOINT_NAMES)))

    def _estimate_state(self, tr: _Tree, frame: str, q, W):
        """Camera vision: the feedback at the first state, and at a change of support point
        the dead-reckoned support point moved by the encoders."""
        core = self.core
        if core.feedback is None:
            core.feedback = ControllerCore.initial_feedback(policy=self.estimate_policy, q=q,
                                                            W_p_root=W)
        elif frame != self._frame:
            core.on_support_change(tree=tr.tree, kt=tr.kt, q=q,
                                   old_root=Root(*T.parse_frame(self._frame)))
        self._frame = frame

    def _vision_correction(self, tr: _Tree, q, W, delta, tau):
        """Add J_h^T dF for a head measurement off by ``-delta`` from the state's head point:
        the Visual Lifting force is linear in the head position (Eq. 16)."""
        from biped_sim.kinematics import body_point_jacobian, forward_kinematics

        self.vision_corrections += 1
        fr = forward_kinematics(tr.tree, q=q, W_p_root=np.zeros(3))
        J = body_point_jacobian(tr.tree, q=q, body=int(tr.head_body), B_offset=tr.head_off,
                                frames=fr)
        kp = np.asarray(self.params.kp, dtype=float)
        if self.params.psi_axes == 'head_fixed':
            R = self.core.WR[int(tr.head_body)]
            dF = R @ (kp * (R.T @ delta))
        else:
            dF = kp * delta
        from biped_sim.tree import HEAD_CHAIN

        for j in HEAD_CHAIN:
            if j != 1:
                tau[j] += J[:, j] @ dF


#: the vision node is in ideal mode: its estimates are the true poses, used as they come
IDEAL = 'ideal'


def _ignore(msg):
    pass


def _stamp(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def main(args=None):
    """``ros2 run vla_biped controller [--ros-args --params-file config/params.yaml]``."""
    return run_node(ControllerNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
