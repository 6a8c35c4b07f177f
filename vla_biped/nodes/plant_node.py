"""The ``plant`` node: the hybrid dynamics as a ROS 2 node (``ros2 run vla_biped plant``).

A thin adapter over :class:`biped_sim.plant.Plant`: no physics here.  Per sampling period
(``T``, the model's ``sampling_time``) it

1. publishes the state at ``t_k`` (topic table: :mod:`vla_biped.nodes.topics`, order:
   ``topics.CLOCK_RULE``): ``/clock`` every ``clock_decimation`` periods and whenever
   another message precedes the state, the events of the last period, footsteps, gait mode
   and support side on change, then ``/joint_states`` (the full state: the 16 joints and the
   floating root, one message), then ``/energy``, ``/tf``, the contact wrenches and the true
   head pose at their decimations;
2. at a control instant (``t_k`` a multiple of ``control_period``) waits for the
   controller's command on ``/effort_controller/commands`` -- **lockstep**: nothing
   advances until it arrives, so a run is deterministic whatever the load; between control
   instants the last command is held (zero-order hold);
3. appends the closed-loop log row of the period (``biped_sim.log.log_step``, exactly
   as the in-process loop does) and advances one period with ``Plant.step(tau=...)``.

On rclpy most periods take a fast path (:meth:`PlantNode._quiet_period`): where the next
state is due for nothing but ``/joint_states`` and the period is one advance with no event,
one compiled call (``plant_period.quiet_period``) goes from the command's CDR to the next
state's CDR -- the same state, log row and bytes as steps 1-3, with their Python left out.

Command timeout (wall clock, ``command_timeout_s``): the plant applies ``timeout_policy``
(``zero`` torque or ``hold`` the last command) for that control period, publishes a
``command_timeout`` status (WARN) on ``/gait/events`` and logs a warning; after
``max_missed_commands`` consecutive timeouts it ends the run (``run_end`` with message
``controller_lost``).  It never blocks forever.  rclpy: a steady-clock timer checks the
deadline (and, before t = 0, waits up to ``startup_timeout_s`` for the controller and the
vision node to be connected); embedded: the graph runner calls :meth:`command_timeout`
when the graph is idle, since then nothing can still bring the command.

The run ends at ``duration_s`` (as ``ClosedLoop``: while a whole period still fits), at a
fall, or when asked (:meth:`end_run`); the plant then publishes a ``run_end`` status and the
final ``/energy``, and on rclpy shuts its process down (``rclpy.try_shutdown``), which ends
the launch.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Dict, List, NamedTuple, Optional

import numpy as np

from biped_sim import contact as C
from biped_sim import kernel as K
from biped_sim.frames import point_world, quat_from_matrix
from biped_sim.log import L_LEN
from biped_sim.model import Model, load as load_model
from biped_sim.plant import Plant
from vla_biped.ros import ParamError
from vla_biped.ros.runtime import RCLPY, NodeBase, run_node
from biped_sim.tree import Root, other

from . import topics as T
from .handshake import pending, wait_for_parameter
from .plant_period import Q_BAD, PeriodArgs, period_args, plant_period, quiet_period
from .wire import (BatchWriter, CdrError, Float64ArrayDecoder, Wire, clock_cdr, joint_state_cdr,
                   pose_stamped_cdr, wrench_stamped_cdr)

POLICIES = ('zero', 'hold')
#: rclpy: how often the start handshake asks the graph whether every subscriber is matched [s]
HANDSHAKE_PERIOD_S = 0.05
#: exit status of the plant process (and so of ``biped launch``) per end of the run
EXIT_STATUS = {'duration': 0, 'fall': 0, 'interrupted': 130, 'controller_lost': 3}
WORLD = 'world'
BASE = 'pelvis'
DIAG_HW = 'plant'
_ENERGY_DIMS = [(name, 1, 1) for name in T.ENERGY_FIELDS]


@functools.lru_cache(maxsize=8)
def model_for(config: str) -> Model:
    """The model of a ``config`` parameter ('' = the package's config/model.yaml)."""
    return load_model(config or None)


@dataclass
class TreeInfo:
    """Index maps of one support-rooted tree: anatomical joint i (JOINT_NAMES order) is tree
    coordinate perm[i], angle = sgn[i] * q[perm[i]]."""
    root: Root
    perm: np.ndarray
    sgn: np.ndarray
    pelvis: int
    pelvis_com: np.ndarray
    head_body: int
    head_off: np.ndarray

    @classmethod
    def of(cls, tree, psi_point: str) -> 'TreeInfo':
        perm = np.array([tree.joint_names.index(n) for n in T.JOINT_NAMES], dtype=np.int64)
        hb, hoff = tree.point(psi_point)
        pel = tree.body_names.index(BASE)
        return cls(tree.root, perm, np.asarray(tree.sign, dtype=float)[perm], pel,
                   np.array(tree.com[pel], dtype=float), int(hb), np.array(hoff, dtype=float))


def state_coordinates(position, perm: np.ndarray, sgn: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The tree coordinates of a ``/joint_states`` position (``topics.STATE_JOINT_NAMES``
    order) into ``q`` (n,), and the root's world position W_p_root (3,) [m], returned: the
    inverse of what the plant publishes (tree angle = sign * anatomical angle; y1, q1 and the
    root from the virtual joints), exact in float64.  ``perm``, ``sgn``: the tree's index map
    (:class:`TreeInfo`)."""
    pos = np.asarray(position, dtype=np.float64)
    nj = len(T.JOINT_NAMES)
    q[perm] = sgn * pos[:nj]
    q[0], q[1] = pos[nj + 3], pos[nj + 4]
    return np.array(pos[nj:nj + 3])


class StateFrames:
    """World frames of ``/joint_states`` messages by the plant's compiled kinematics, bit for
    bit the plant's for the same state (the recorder's derived /tf, the camera's head pose):
    per support pivot frame the packed tree and its :class:`TreeInfo`, built once."""

    def __init__(self, model: Model, psi_point: str = 'head_top'):
        self.model, self.psi_point = model, psi_point
        self._trees: Dict[str, tuple] = {}
        n = model.tree().n
        self._ws = K.workspace(n)
        self._q = np.zeros(n)
        self.WR = np.zeros((n, 3, 3))
        self.Wp = np.zeros((n, 3))

    def of(self, frame_id: str, position) -> tuple:
        """(TreeInfo, W_p_root (3,) [m]) of the state with support pivot frame ``frame_id``
        and ``/joint_states`` position ``position``; its world frames (root at the origin)
        are left in :attr:`WR`, :attr:`Wp`."""
        hit = self._trees.get(frame_id)
        if hit is None:
            tree = self.model.tree(Root(*T.parse_frame(frame_id)))
            hit = self._trees[frame_id] = (K.pack(tree), TreeInfo.of(tree, self.psi_point))
        kt, info = hit
        W = state_coordinates(position, info.perm, info.sgn, self._q)
        K._joint_transforms(kt, self._q, self._ws.R, self._ws.ph)
        C.world_frames(kt, self._ws, self.WR, self.Wp)
        return info, W


class _Due(NamedTuple):
    """The decimated messages of one state (PlantNode._decimated_due)."""
    clock: bool
    energy: bool
    tf: bool
    ground_truth: bool
    contacts: bool


def warm_up(model: Model, psi_point: str = 'head_top'):
    """Load (or compile) the kernels a plant node's run calls: one step of a scratch plant
    and one log row, through both the general path and the rclpy fast path
    (``biped warmup`` runs it too, so that no process compiles during a start handshake)."""
    scratch = Plant(model)
    n = scratch.tree.n
    info = TreeInfo.of(scratch.tree, psi_point)
    WR, Wp = np.zeros((n, 3, 3)), np.zeros((n, 3))
    ws = K.workspace(n)
    K._joint_transforms(scratch.kt, scratch.q, ws.R, ws.ph)
    C.world_frames(scratch.kt, ws, WR, Wp)
    log, cnt = np.zeros((3, L_LEN)), np.zeros(1, dtype=np.int64)
    a = period_args(scratch, info, ws=ws, WR=WR, Wp=Wp, log=log, log_n=cnt,
                    fields=np.zeros((3, len(T.STATE_JOINT_NAMES))))
    code, used = plant_period(a, np.zeros(len(T.JOINT_NAMES)), np.int64(0))
    tau = a.tau
    scratch.finish_advance(code=code, used=used, tau=tau)
    # the fast path's kernel on a view of CDR bytes, as the command decoder gives it
    cmd = np.frombuffer(np.zeros(len(T.JOINT_NAMES)).tobytes(), dtype=np.float64)
    code, used, _ = quiet_period(a, cmd, np.int64(scratch.t_ns))
    scratch.finish_advance(code=code, used=used, tau=tau)
    scratch.step(tau=np.zeros(n))
    scratch.contact_forces()
    scratch.link_energies()


def fall_end(plant) -> Optional[str]:
    """The ``run_end`` reason of a plant whose run ended before its duration ('fall', or
    'simulator_failure' when the simulator failed), or None."""
    if plant.fallen is None:
        return None
    return 'simulator_failure' if plant.fallen.simulator else 'fall'


def _positive_int(node, name, default):
    v = node.declare_parameter(name, default).value
    if v < 1:
        raise ParamError(f"{node.get_fully_qualified_name()}: parameter '{name}' must be >= 1, "
                         f'got {v}', name=name)
    return v


def control_steps(node, control_period: float, dt_ns: int) -> int:
    """Sampling periods per control period; a ParamError unless a positive multiple of T."""
    m = round(control_period * 1e9 / dt_ns) if math.isfinite(control_period) else 0
    if m < 1 or abs(m * dt_ns - control_period * 1e9) > 1e-3:
        raise ParamError(
            f"{node.get_fully_qualified_name()}: parameter 'control_period' must be a positive "
            f'multiple of the sampling time {dt_ns * 1e-9:g} s, got {control_period!r}',
            name='control_period')
    return m


class PlantNode(NodeBase):
    """The plant node (see the module doc).  ``model``: a :class:`~biped_sim.model.Model` to use
    instead of loading the ``config`` parameter (embedded graph); ``keep_torques``: keep the
    torque (tree order) applied at every step in :attr:`applied_torques` (tests)."""

    def __init__(self, *, model: Optional[Model] = None, keep_torques: bool = False,
                 node_name: str = 'plant', **kwargs):
        # the clock's source: on rclpy its clock does not follow its own /clock
        super().__init__(node_name, use_sim_time=False, **kwargs)
        par = self.declare_parameter
        fqn = self.get_fully_qualified_name()
        config = par('config', '').value
        self.model = model if model is not None else model_for(config)
        cfg = self.model.config
        self.dt_ns = int(cfg.sampling_time_ns)
        duration_s = par('duration_s', 30.0).value
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ParamError(f"{fqn}: parameter 'duration_s' must be positive, got "
                             f'{duration_s!r}', name='duration_s')
        self.duration_ns = int(round(duration_s * 1e9))
        self.control_steps = control_steps(self, par('control_period', self.dt_ns / 1e9).value,
                                           self.dt_ns)
        self.psi_point = par('psi_point', str(cfg.choice('psi_point'))).value
        if self.psi_point not in ('head_top', 'head_centre'):
            raise ParamError(f"{fqn}: parameter 'psi_point' must be head_top or head_centre, "
                             f'got {self.psi_point!r}', name='psi_point')
        self.command_timeout_s = par('command_timeout_s', 1.0).value
        if not self.command_timeout_s > 0:
            raise ParamError(f"{fqn}: parameter 'command_timeout_s' must be positive",
                             name='command_timeout_s')
        self.timeout_policy = par('timeout_policy', 'zero').value
        if self.timeout_policy not in POLICIES:
            raise ParamError(f"{fqn}: parameter 'timeout_policy' must be one of {POLICIES}, got "
                             f'{self.timeout_policy!r}', name='timeout_policy')
        self.max_missed = _positive_int(self, 'max_missed_commands', 10)
        self.startup_timeout_s = par('startup_timeout_s', 30.0).value
        self.tf_dec = _positive_int(self, 'tf_decimation', 50)
        self.contact_dec = _positive_int(self, 'contact_decimation', 10)
        self.energy_dec = _positive_int(self, 'energy_decimation', 500)
        self.clock_dec = _positive_int(self, 'clock_decimation', 50)
        self.gt_dec = _positive_int(self, 'ground_truth_decimation', 50)
        # every decimation, and the periods of the books' check (Plant.check_books_if_due)
        self._due_periods = (self.tf_dec, self.contact_dec, self.energy_dec, self.clock_dec,
                             self.gt_dec,
                             math.lcm(Plant.BOOK_CHECK_NS, self.dt_ns) // self.dt_ns)

        self.wait_for = wait_for_parameter(self)
        self.exit_status = 0
        self.wire = Wire(self.runtime)
        self._pub = {t.name: self.create_publisher(t.type, t.name, T.writer_qos(t))
                     for t in T.published_by('plant') if t.name != '/tf' or self.wire.has_tf}
        self._pub_state = self._pub['/joint_states']
        if not self.wire.has_tf:
            self.get_logger().warning(
                "tf2_msgs is not installed: the plant does not publish /tf (the recorder "
                "derives world -> pelvis from the state, at tf_decimation)")
        cmd = T.topic(T.COMMAND_TOPIC)
        #: rclpy: the per-period messages go out and come in as CDR (vla_biped.nodes.wire)
        self._raw = self.runtime == RCLPY
        self._batch = None
        self._contact_batches: Dict[str, BatchWriter] = {}
        if self._raw:
            # the states for the recorder, in batches (topics.LOCKSTEP_TOPICS)
            bt = T.batch_topic('/joint_states')
            self._batch = BatchWriter(self.create_publisher(T.BATCH_TYPE, bt, T.BATCH_QOS),
                                      T.BATCH_EVERY)
            # ... and the contact forces (topics.CONTACT_TOPICS)
            self._contact_batches = {
                name: BatchWriter(self.create_publisher(T.BATCH_TYPE, T.batch_topic(name), T.BATCH_QOS),
                                  T.BATCH_EVERY) for name in T.CONTACT_TOPICS}
            self._decode_cmd = Float64ArrayDecoder()
            self._cmd_sub = self.create_subscription(cmd.type, cmd.name, self._on_command_cdr,
                                                     cmd.qos, raw=True)
        else:
            self._cmd_sub = self.create_subscription(cmd.type, cmd.name, self._on_command,
                                                     cmd.qos)

        pl = self.plant = Plant(self.model)
        pl.on_exchange = self.publish_exchange_state
        cap = self.duration_ns // self.dt_ns + 2
        self.log = np.zeros((cap, L_LEN))
        self._log_n = np.zeros(1, dtype=np.int64)
        self._ws = K.workspace(pl.tree.n)
        self._WR = np.zeros((pl.tree.n, 3, 3))
        self._Wp = np.zeros((pl.tree.n, 3))
        self._trees: Dict[Root, TreeInfo] = {}
        self._cmd = np.zeros(len(T.JOINT_NAMES))      # held command (anatomical)
        self._applied = np.zeros(len(T.JOINT_NAMES))  # applied over the last period
        self.keep_torques = keep_torques
        self.applied_torques: List[np.ndarray] = []
        self._n_events = 0
        self._n_footsteps = 0
        self._last_side = None
        self._last_mode_key = None
        self._last_mode = None
        self._side_at_step = pl.root.side
        self._frames_t = -1
        self._nj = len(T.JOINT_NAMES)
        self._ns = len(T.STATE_JOINT_NAMES)
        #: /joint_states position, velocity, effort of the state (t_ns, tree) _fields_at,
        #: from plant_period
        self._fields = np.zeros((3, self._ns))
        self._fields_at = None
        # rclpy: the arrays are copied into the CDR: one set of buffers serves every period
        self._state_buf = (None if self.runtime != RCLPY else
                           (np.empty(self._ns), np.zeros(self._ns), np.zeros(self._ns)))
        ctx = self.context
        self._set_time = ctx.set_time if ctx is not None else None
        # run state
        self.started = False
        self.finished = False
        self.done = False
        self.end_reason: Optional[str] = None
        self.waiting = False
        self._wait_start = 0.0
        self._missed_in_row = 0
        self.command_timeouts = 0
        self.timeout_log: List[tuple] = []     # (t_ns, waited_s, policy)
        self.stray_commands = 0
        self.bad_commands = 0
        self.commands = 0
        self.quiet_periods = 0      # periods the rclpy fast path took (_quiet_period)
        self._timer = None
        self._start_wall = time.monotonic()
        if self.runtime == RCLPY:
            self._setup_rclpy()

    # ------------------------------------------------------------------ helpers
    @property
    def t_ns(self) -> int:
        return self.plant.t_ns

    def log_rows(self) -> np.ndarray:
        """The closed-loop log (rows of biped_sim.log.LOG_NAMES) so far."""
        return self.log[: int(self._log_n[0])].copy()

    def _info(self, tree) -> TreeInfo:
        if tree is self._info_tree:
            return self._info_last
        info = self._trees.get(tree.root)
        if info is None:
            info = self._trees[tree.root] = TreeInfo.of(tree, self.psi_point)
        self._info_tree, self._info_last = tree, info
        return info

    _info_tree = None
    _info_last = None

    def _frames(self):
        """World frames (root at the origin) of the current state, computed once per state."""
        pl = self.plant
        if self._frames_t != pl.t_ns or self._frames_tree is not pl.tree:
            K._joint_transforms(pl.kt, pl.q, self._ws.R, self._ws.ph)
            C.world_frames(pl.kt, self._ws, self._WR, self._Wp)
            self._frames_t = pl.t_ns
            self._frames_tree = pl.tree
        return self._WR, self._Wp

    _frames_tree = None

    def _is_control_instant(self) -> bool:
        return (self.plant.t_ns // self.dt_ns) % self.control_steps == 0

    def _event(self, level: int, kind: str, message: str, t_ns: int, side: str = '', **values):
        vals = {'t_ns': str(int(t_ns)), 'side': side}
        vals.update({k: str(v) for k, v in values.items()})
        self._pub['/gait/events'].publish(
            self.wire.diagnostic(level, kind, message, DIAG_HW, vals))

    # ------------------------------------------------------------------ publishing
    def publish_state(self, final: Optional[str] = None):
        """The messages of the state at t_k, in the order of topics.CLOCK_RULE: ``/clock``
        (when due, or when an event or on-change message precedes the state), the events,
        footsteps, support side and gait mode (the controller reads them before the state),
        ``/joint_states`` (the one state message), then the decimated topics."""
        pl = self.plant
        w = self.wire
        pub = self._pub
        t = pl.t_ns
        k = t // self.dt_ns
        if self._set_time is not None:
            self._set_time(t)           # embedded: the taps log at t_k from here on
        evs = pl.events
        side = pl.root.side
        mkey = pl.mode_key()
        name = None
        if mkey != self._last_mode_key:
            self._last_mode_key = mkey
            name = pl.gait_mode().name
            if name == self._last_mode:
                name = None
        before = (final is not None or self._n_events < len(evs)
                  or self._n_footsteps < len(pl.support_positions)
                  or side != self._last_side or name is not None)
        due = self._decimated_due(k, final)
        if before or due.clock:
            self._publish_clock(t)
        # hybrid events of the last period (and exchanges' footsteps)
        for i in range(self._n_events, len(evs)):
            e = evs[i]
            level = T.EVENT_KINDS.get(e.kind, (0, ''))[0]
            # the ordinal keeps two equal events of one instant apart (a bag reader drops
            # byte-identical records at one log time as duplicates)
            self._event(level, e.kind, e.detail, e.t_ns, e.side, index=i)
        self._n_events = len(evs)
        while self._n_footsteps < len(pl.support_positions):
            i = self._n_footsteps
            stamp = 0 if i == 0 else pl.exchange_times_ns[i - 1]
            first = pl.model.config.support_side
            fside = first if i % 2 == 0 else other(first)   # every exchange swaps the side
            ankle = pl.point(f'{fside}_ankle')
            pub['/gait/footstep'].publish(
                w.point_stamped(stamp, WORLD, (ankle[0], pl.support_positions[i], ankle[2])))
            self._n_footsteps += 1
        if side != self._last_side:
            self._last_side = side
            pub['/gait/support_side'].publish(w.string(side))
        if name is not None:
            self._last_mode = name
            pub['/gait/mode'].publish(w.string(name))
        if final is not None:
            self._publish_run_end(final)
        info = self._info(pl.tree)
        W = pl.W_p_root
        frame, pos, vel, eff = self._state_fields(info)
        if self._raw:     # rclpy: the CDR itself (wire.joint_state_cdr), no message object
            cdr = joint_state_cdr(t, frame, T.STATE_JOINT_NAMES, pos, vel, eff)
            pub['/joint_states'].publish(cdr)
            # after the publish: every later message of this period has a later source
            # timestamp (the recorder's time mark of the state)
            self._batch.add(t, cdr, time.time_ns())
        else:
            pub['/joint_states'].publish(w.joint_state(t, frame, T.STATE_JOINT_NAMES, pos, vel,
                                                       eff))
        # decimated: after the state (the controller is computing meanwhile)
        if due.energy:
            self._publish_energy()
        tf_due, gt_due = due.tf, due.ground_truth
        if tf_due or gt_due:
            WR, Wp = self._frames()
            if tf_due:
                pel = point_world(WR, Wp, info.pelvis, info.pelvis_com, W)
                pub['/tf'].publish(w.tf([(t, WORLD, BASE, pel,
                                          quat_from_matrix(WR[info.pelvis]))]))
        if due.contacts:
            self._publish_contacts(t - self.dt_ns)
        if gt_due:
            head = point_world(WR, Wp, info.head_body, info.head_off, W)
            quat = quat_from_matrix(WR[info.head_body])
            # rclpy: the CDR itself (no message object on the way out of the period)
            pub['/head_pose/ground_truth'].publish(
                pose_stamped_cdr(t, WORLD, head, quat) if self._raw
                else w.pose_stamped(t, WORLD, head, quat))
        self._quiet_until_k = self._next_due_k(k)

    def _next_due_k(self, k: int) -> int:
        """The first state after the state ``k`` that is due for more than ``/joint_states``
        alone (a decimated topic, the books' check, the end of the run): the fast path
        (:meth:`_quiet_period`) takes the periods before it.  0 where there is no fast path
        (not rclpy, several periods per command, torques kept)."""
        if not self._raw or self.control_steps != 1 or self.keep_torques:
            return 0
        nxt = (self.duration_ns - self.dt_ns) // self.dt_ns + 1
        for d in self._due_periods:
            nxt = min(nxt, (k // d + 1) * d)
        return nxt

    _quiet_until_k = 0

    def _period_args(self) -> PeriodArgs:
        """:class:`PeriodArgs` of the current support tree and plant records (made again
        when a re-rooting or a state reset replaced any of them)."""
        pl = self.plant
        a = self._pargs
        rec = pl.kernel_buffers()
        if (a is None or a.hs is not rec.hs or a.sc is not rec.sc or a.kt is not pl.kt
                or a.geo is not pl.geo or a.W_p_root is not pl.W_p_root):
            a = self._pargs = period_args(pl, self._info(pl.tree), ws=self._ws, WR=self._WR,
                                          Wp=self._Wp, log=self.log, log_n=self._log_n,
                                          fields=self._fields)
            self._pargs_tau, self._pargs_cdr = a.tau, a.cdr
        return a

    _pargs = None
    _pargs_tau = None
    _pargs_cdr = None

    def _state_fields(self, info: TreeInfo):
        """(frame id, position, velocity, effort) of ``/joint_states`` at the current state:
        the 16 joints (anatomical) and the floating root's 5 virtual joints after them."""
        pl = self.plant
        at = self._fields_at
        if at is not None and at[0] == pl.t_ns and at[1] is pl.tree:
            # plant_period's, of this state (rclpy: copied into the CDR; embedded: messages
            # share their arrays, so each state gets its own)
            f = self._fields if self._state_buf is not None else self._fields.copy()
            return T.frame_of(pl.root.side, pl.root.pivot), f[0], f[1], f[2]
        q, qd, W = pl.q, pl.qd, pl.W_p_root
        nj = self._nj
        pos = self._pos_buf()
        vel = self._vel_buf()
        pos[:nj] = info.sgn * q[info.perm]
        pos[nj:] = (W[0], W[1], W[2], q[0], q[1])
        vel[:nj] = info.sgn * qd[info.perm]
        vel[nj + 3] = qd[0]
        vel[nj + 4] = qd[1]
        eff = self._eff_buf()
        eff[:nj] = self._applied
        return T.frame_of(pl.root.side, pl.root.pivot), pos, vel, eff

    def state_only(self) -> bool:
        """Whether :meth:`publish_state` (not final) would now publish ``/joint_states`` and
        nothing else: no clock, event, footstep, support side, gait mode or decimated topic
        due.  Asked, with :meth:`state_cdr`, by the loop's bag writer
        (``vla_biped.nodes.loop_bag``), which takes such a state straight to the bag."""
        pl = self.plant
        k = pl.t_ns // self.dt_ns
        if (self._n_events < len(pl.events) or self._n_footsteps < len(pl.support_positions)
                or pl.root.side != self._last_side or pl.mode_key() != self._last_mode_key):
            return False
        return not any(self._decimated_due(k, None))

    def _decimated_due(self, k: int, final: Optional[str]) -> '_Due':
        """Which decimated messages the state k publishes (all at the final state but the
        clock, which precedes anything else there anyway)."""
        end = final is not None
        return _Due(clock=k % self.clock_dec == 0, energy=end or k % self.energy_dec == 0,
                    tf=(end or k % self.tf_dec == 0) and '/tf' in self._pub,
                    ground_truth=end or k % self.gt_dec == 0,
                    contacts=k >= 1 and (end or k % self.contact_dec == 0))

    def state_cdr(self) -> bytes:
        """The CDR of the ``/joint_states`` message :meth:`publish_state` publishes now
        (the bytes the recorder writes of it: ``wire.ser_joint_state`` of the message)."""
        frame, pos, vel, eff = self._state_fields(self._info(self.plant.tree))
        return joint_state_cdr(self.plant.t_ns, frame, T.STATE_JOINT_NAMES, pos, vel, eff)

    def _publish_clock(self, t: int):
        if t != self._clock_t:
            self._clock_t = t
            self._pub['/clock'].publish(clock_cdr(t) if self._raw else self.wire.clock(t))

    _clock_t = -1

    def _pos_buf(self):
        # embedded messages are shared by reference: a fresh array per message; rclpy copies
        return self._state_buf[0] if self._state_buf is not None else np.empty(self._ns)

    def _vel_buf(self):
        return self._state_buf[1] if self._state_buf is not None else np.zeros(self._ns)

    def _eff_buf(self):
        return self._state_buf[2] if self._state_buf is not None else np.zeros(self._ns)

    def _publish_energy(self):
        pl = self.plant
        b = pl.books
        le = pl.link_energies()
        data = (b.input, b.viscous, b.friction, b.impact, b.stop_impact, b.constraint_work,
                b.stop_work, le.E_p, le.E_k, le.E_v, le.E_Q, pl.E_Q0)
        sp = pl.support_pull
        data += (sp.time_s, sp.impulse_ns, sp.min_force_n)
        self._pub['/energy'].publish(self.wire.float64_array(data, _ENERGY_DIMS))

    def _publish_contacts(self, stamp: int):
        f = self.plant.contact_forces()
        sup = (0.0, f['support_tangential'], f['support_normal'])
        free = (0.0, f['free_toe_tangential'] + f['free_heel_tangential'],
                f['free_toe_normal'] + f['free_heel_normal'])
        left, right = (sup, free) if self._side_at_step == 'left' else (free, sup)
        if self._raw:      # the CDR itself, to the topic (a viewer's) and the recorder's batch
            t = self.plant.t_ns
            for name, force in (('/contact/left_foot', left), ('/contact/right_foot', right)):
                cdr = wrench_stamped_cdr(stamp, WORLD, force)
                self._pub[name].publish(cdr)
                self._contact_batches[name].add(t, cdr)
            return
        self._pub['/contact/left_foot'].publish(self.wire.wrench_stamped(stamp, WORLD, left))
        self._pub['/contact/right_foot'].publish(self.wire.wrench_stamped(stamp, WORLD, right))

    def _publish_run_end(self, reason: str):
        pl = self.plant
        level = 0 if reason == 'duration' else (2 if reason in ('fall', 'simulator_failure') else 1)
        self._event(level, 'run_end', reason, pl.t_ns, pl.root.side, steps=pl.steps,
                    sim_time_s=repr(pl.t_ns * 1e-9), command_timeouts=self.command_timeouts)

    def publish_exchange_state(self, plant: Plant, t_ns: int):
        """Before a re-rooting at ``t_ns``: the state of ``plant`` (a Plant, or what has its
        ``root``, ``tree``, ``q``, ``qd``, ``W_p_root``) the controller restarts its
        reference slide from, with the command applied over the period."""
        info = self._info(plant.tree)
        q, qd, W = plant.q, plant.qd, plant.W_p_root
        pos = np.concatenate((info.sgn * q[info.perm], (W[0], W[1], W[2], q[0], q[1])))
        vel = np.concatenate((info.sgn * qd[info.perm], (0.0, 0.0, 0.0, qd[0], qd[1])))
        eff = np.concatenate((self._cmd, np.zeros(len(T.SUPPORT_JOINT_NAMES))))
        self._pub['/gait/exchange_state'].publish(self.wire.joint_state(
            t_ns, T.frame_of(plant.root.side, plant.root.pivot),
            T.STATE_JOINT_NAMES, pos, vel, eff))

    # ------------------------------------------------------------------ running
    def start(self):
        """Publish the state at t = 0 and begin (idempotent)."""
        if self.started:
            return
        self.started = True
        self._start_wall = time.monotonic()
        final = 'duration' if self.duration_ns < self.dt_ns else None
        self.publish_state(final)
        if final:
            self._finish(final)
        else:
            self._continue()

    def _continue(self):
        """After a state was published: wait for a command at a control instant, else hold."""
        while not self.finished:
            if self._is_control_instant():
                self.waiting = True
                self._wait_start = time.monotonic()
                return
            self._step_once()

    def _step_once(self):
        pl = self.plant
        tree = pl.tree
        if pl.fallen is not None:
            pl.step(tau=np.zeros(tree.n))      # raises PlantFallen, as it always did
        t0 = pl.t_ns
        a = self._period_args()
        # the torque map, the frames of the state, its log row and the period's first
        # advance in one compiled call (plant_period); the plant takes the period back
        code, used = plant_period(a, self._cmd, np.int64(t0))
        self._after_period(code, used, t0, tree)

    def _after_period(self, code: int, used: float, t0: int, tree):
        """The period from ``t0`` on ``tree`` after its first advance (``code``, ``used``),
        to the next state published."""
        pl = self.plant
        self._take_period(code, used, t0, tree)
        pl.check_books_if_due()
        final = fall_end(pl)
        if final is None and pl.t_ns + self.dt_ns > self.duration_ns:
            final = 'duration'
        self.publish_state(final)
        if final:
            self._finish(final)

    def _take_period(self, code: int, used: float, t0: int, tree):
        """What the node keeps of the period from ``t0`` on ``tree`` (the frames, the applied
        command, the support side), and the plant's take of it after its first advance."""
        pl = self.plant
        tau = self._pargs_tau
        self._frames_t, self._frames_tree = t0, tree
        if self.keep_torques:
            self.applied_torques.append(tau.copy())
        self._applied = self._cmd
        self._side_at_step = pl.root.side
        pl.finish_advance(code=code, used=used, tau=tau)
        # the state's /joint_states fields as plant_period left them, if the tree stood
        self._fields_at = (pl.t_ns, tree) if code == C.R_DONE and pl.tree is tree else None

    def _accept(self, data: np.ndarray):
        """A valid command ``data`` (16 efforts) becomes the held one."""
        self.commands += 1
        self._cmd = data.copy()
        self._missed_in_row = 0

    def _quiet_period(self, data: np.ndarray) -> bool:
        """rclpy: the period under the command ``data`` (16 efforts, as decoded) on the fast
        path, where it can be quiet: the next state due for nothing but ``/joint_states``
        (``_quiet_until_k``) and the period one advance with no event (``quiet_period``);
        what the general path (``_on_data``, ``_step_once``, ``publish_state``) does of such a
        period, in less Python -- the same state, log and CDR.  Where the period turns out not
        to be quiet it goes on with the general path; False (nothing done) where the command
        is not finite or the next state is due for more."""
        pl = self.plant
        t0 = pl.t_ns
        if t0 // self.dt_ns + 1 >= self._quiet_until_k or pl.pending_exchange:
            return False
        a = self._period_args()
        code, used, quiet = quiet_period(a, data, np.int64(t0))
        if code == Q_BAD:
            return False
        self._accept(data)
        tree = pl.tree
        if not quiet:
            self.waiting = False
            self._after_period(code, used, t0, tree)
            self._continue()
            return True
        self._take_period(code, used, t0, tree)
        t = pl.t_ns
        self.quiet_periods += 1
        cdr = self._pargs_cdr.tobytes()
        self._pub_state.publish(cdr)
        self._batch.add(t, cdr, time.time_ns())
        self._wait_start = time.monotonic()
        return True

    def _batches(self) -> List[BatchWriter]:
        """rclpy: the plant's batch writers (the state's, the contact forces'); else none."""
        return [] if self._batch is None else [self._batch, *self._contact_batches.values()]

    def _finish(self, reason: str):
        for batch in self._batches():
            batch.flush()
        self.finished = True
        self.waiting = False
        self.end_reason = reason
        pl = self.plant
        msg = (f'run ended ({reason}) at t = {pl.t_ns * 1e-9:.4f} s after {pl.steps} support '
               f'exchange(s)')
        if pl.fallen is not None:
            msg += f': {pl.fallen.reason}'
        if self.command_timeouts:
            msg += f'; {self.command_timeouts} command timeout(s), policy {self.timeout_policy}'
        wall = time.monotonic() - self._start_wall
        if wall > 0:
            # from t = 0 (handshake and loading excluded): what biped bench reads
            msg += f'; {wall:.3f} s wall, real-time factor {pl.t_ns * 1e-9 / wall:.4f}'
        if self._raw:
            msg += f'; {self.quiet_periods} of {pl.t_ns // self.dt_ns} periods on the fast path'
        self.get_logger().info(msg)
        self.exit_status = EXIT_STATUS.get(reason, 1)
        # rclpy: run_node ends the process (after drain: every message delivered)
        self.done = True

    def end_run(self, reason: str = 'interrupted'):
        """End the run now (Ctrl-C, controller lost): report it and publish the final energy."""
        if self.finished:
            return
        self.publish_end(reason)
        self._finish(reason)

    def publish_end(self, reason: str):
        """What an ended run sends at the state reached: the end on /clock, the ``run_end``
        status, the final /energy."""
        self._publish_clock(self.plant.t_ns)
        self._publish_run_end(reason)
        self._publish_energy()

    def held(self, *, applied: np.ndarray, command: np.ndarray, side_at_step: str):
        """Set what the next published state says of the period that ended at it -- the
        ``applied`` command (anatomical, 16) and the support side during it -- and the held
        ``command`` an exchange state carries.  :meth:`_step_once` keeps them itself; a
        replay of a run (``vla_biped.nodes.loop_bag``) sets them per period."""
        self._applied, self._cmd, self._side_at_step = applied, command, side_at_step

    def tree_info(self, tree) -> TreeInfo:
        """The index maps (:class:`TreeInfo`) of a support-rooted tree of this model."""
        return self._info(tree)

    def _on_command_cdr(self, cdr: bytes):
        if self.finished or not self.waiting:
            self.stray_commands += 1
            return
        try:
            data = self._decode_cmd(cdr)
        except CdrError as exc:
            self.bad_commands += 1
            self._event(1, 'bad_command', f'undecodable: {exc}', self.plant.t_ns,
                        self.plant.root.side)
            return
        if data.shape[0] == self._nj and self._quiet_period(data):
            return
        self._on_data(data)

    def _on_command(self, msg):
        if self.finished or not self.waiting:
            self.stray_commands += 1
            return
        self._on_data(np.asarray(msg.data, dtype=np.float64))

    def _on_data(self, data: np.ndarray):
        if data.shape != (len(T.JOINT_NAMES),) or not np.all(np.isfinite(data)):
            self.bad_commands += 1
            self._event(1, 'bad_command', f'{data.shape[0]} efforts, finite: '
                        f'{bool(np.all(np.isfinite(data)))}', self.plant.t_ns,
                        self.plant.root.side)
            return
        self._accept(data)
        self.waiting = False
        self._step_once()
        self._continue()

    def command_timeout(self, waited_s: Optional[float] = None):
        """No command came for the current control period: apply the timeout policy."""
        if not self.waiting or self.finished:
            return
        pl = self.plant
        waited = time.monotonic() - self._wait_start if waited_s is None else waited_s
        self.command_timeouts += 1
        self._missed_in_row += 1
        self.timeout_log.append((pl.t_ns, waited, self.timeout_policy))
        self._event(1, 'command_timeout', f'no command for t = {pl.t_ns} ns; policy '
                    f'{self.timeout_policy}', pl.t_ns, pl.root.side, policy=self.timeout_policy,
                    waited_s=f'{waited:.6f}', in_a_row=self._missed_in_row)
        if self.command_timeouts <= 3 or self._missed_in_row >= self.max_missed:
            self.get_logger().warning(
                f'no torque command for t = {pl.t_ns * 1e-9:.4f} s within '
                f'{self.command_timeout_s:g} s: applying {self.timeout_policy} '
                f'({self._missed_in_row} in a row)')
        if self._missed_in_row >= self.max_missed:
            self.end_run('controller_lost')
            return
        if self.timeout_policy == 'zero':
            self._cmd = np.zeros(len(T.JOINT_NAMES))
        self.waiting = False
        self._step_once()
        self._continue()

    # ------------------------------------------------------------------ rclpy
    def _setup_rclpy(self):
        """rclpy only: load the compiled kernels now (a cold JIT cache takes minutes: that
        must not fall into the first period), then a steady-clock timer (the sim clock stands
        still while waiting) for the start handshake and the command deadline (rclpy Jazzy
        ``Node.create_timer(..., clock=)``)."""
        from rclpy.clock import Clock, ClockType

        self._warm_up()
        self._start_wall = self._last_report = time.monotonic()
        self._last_check = 0.0
        self._writers = {name: p._pub for name, p in self._pub.items()}
        for batch in self._batches():
            self._writers[batch.pub.topic_name] = batch.pub._pub
        period = min(0.01, self.command_timeout_s / 4.0)
        self._timer = self.ros_node.create_timer(period, self._on_wall_timer,
                                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _warm_up(self):
        """The kernels the run calls, loaded (or compiled) now: :func:`warm_up`."""
        warm_up(self.model, self.psi_point)

    def _on_wall_timer(self):
        if self.finished:
            return
        now = time.monotonic()
        if not self.started:
            # the graph queries cost milliseconds of CPU each (every topic's endpoints): 20 Hz
            # is enough for the handshake, and leaves the cores to the nodes still starting
            if now - self._last_check < HANDSHAKE_PERIOD_S:
                return
            self._last_check = now
            waiting = pending(self.ros_node, self._writers, self.wait_for)
            if 'controller' in self.wait_for and not self._pub_count_ok():
                waiting.append(f'{T.COMMAND_TOPIC}: no matched controller publisher')
            if not waiting:
                self.get_logger().info(
                    f'every subscriber matched ({", ".join(self.wait_for) or "none"}) after '
                    f'{now - self._start_wall:.2f} s: starting t = 0')
                self.start()
            elif now - self._start_wall > self.startup_timeout_s:
                self.get_logger().warning(
                    f'starting after {self.startup_timeout_s:g} s without a complete graph: '
                    + '; '.join(waiting))
                self.start()
            elif now - self._last_report > 5.0:
                self._last_report = now
                self.get_logger().info('start handshake: ' + '; '.join(waiting))
            return
        if self.waiting and now - self._wait_start >= self.command_timeout_s:
            self.command_timeout(now - self._wait_start)

    def drain(self, timeout_s: float = 2.0):
        """rclpy, at the end of the process: a run still going ends as interrupted (its
        ``run_end`` and final ``/energy`` published), and every message is delivered to the
        matched readers before the writers go."""
        from rclpy.duration import Duration

        if not self.finished:
            if self.started:
                self.end_run('interrupted')
            else:
                self.finished, self.end_reason, self.exit_status = True, 'interrupted', 130
                return
        for pub in list(self._pub.values()) + [b.pub for b in self._batches()]:
            pub._pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def _pub_count_ok(self) -> bool:
        return self._cmd_sub.get_publisher_count() > 0


def main(args=None):
    """``ros2 run vla_biped plant [--ros-args --params-file config/params.yaml]``."""
    return run_node(PlantNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
