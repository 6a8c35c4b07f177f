"""The topic table of the node graph, as data: names, types, publishers, subscribers,
rates, QoS and meaning.  Nodes create their endpoints from it, the recorder records it,
``docs/topics.md`` is generated from it (:func:`markdown`), and the tests check the running
graph against it.

Conventions used by every topic:

* time: ``header.stamp`` is **simulated** time (the plant's clock, published on ``/clock``);
  the step grid is ``t_k = k * T`` with ``T`` the sampling time (model config,
  ``sampling_time``; 2e-4 s = 200000 ns in the paper);
* frames: ``world`` (W: x lateral to the robot's right, y forward, z up, origin on the
  floor), the URDF links of ``urdf_string(model)`` (pelvis-rooted) and its point frames
  (``left_toe``, ``right_heel``, ``head_top`` ...);
* joints: the 16 anatomical joints in the fixed order :data:`JOINT_NAMES` (the URDF's,
  pelvis outward), angles in the anatomical convention [rad]; the support foot's contact
  state (the two passive coordinates y1, q1 and where the tree's ground frame sits) is
  carried by the virtual joints :data:`SUPPORT_JOINT_NAMES`, which follow the 16 in
  ``/joint_states`` (:data:`STATE_JOINT_NAMES`): the state is one message per period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

from vla_biped.ros.qos import QosProfile

# ----------------------------------------------------------------------------- names

#: Nodes of the graph (embedded runtime and launch file alike), in creation order.
NODES: Tuple[str, ...] = ('robot_state_publisher', 'vision', 'controller', 'plant', 'recorder')

#: What each node is (for the README table).
NODE_ROLES: Dict[str, str] = {
    'plant': 'hybrid dynamics (biped_sim.plant.Plant): owns simulated time, publishes the state, '
             'applies the torque command (lockstep, zero-order hold)',
    'vision': 'head-pose measurement: `ideal` (the paper) the true head pose, zero covariance; '
              '`camera` a simulated head camera + model-based pose estimator (biped_vision)',
    'controller': 'Visual Lifting + feedforward (biped_control.compiled.combined_torque_k)',
    'robot_state_publisher': 'link transforms from /joint_states and the URDF (the ROS 2 package '
                             'in the launch file; an embedded stand-in in vla_biped.nodes.graph; '
                             'without tf2_msgs, as on the PyPI wheels, the recorder derives its '
                             'messages)',
    'recorder': 'rosbag2 MCAP bag of every topic below (BagRecorder; raw reliable KEEP_ALL '
                'subscriptions on rclpy; `ros2 bag record -s mcap` in the launch file)',
}

#: The 16 anatomical joints of /joint_states and /effort_controller/commands, in order
#: (the pelvis-rooted URDF's joint order; ``Model.body.joints``).
JOINT_NAMES: Tuple[str, ...] = (
    'left_hip', 'left_knee', 'left_ankle', 'right_hip', 'right_knee', 'right_ankle',
    'waist', 'trunk_pitch', 'trunk_roll', 'right_shoulder', 'right_elbow', 'right_wrist',
    'left_shoulder', 'left_elbow', 'left_wrist', 'neck')

#: Virtual joints of the floating root (after the 16 of /joint_states, and in
#: /gait/exchange_state): the tree's ground frame in the world
#: (``Plant.W_p_root``, x/y/z [m], velocity 0: it moves only at a re-rooting), the slip of
#: the support contact along y (tree coordinate y1 [m]) and the pivot about x at the support
#: toe or heel (q1 [rad]).  ``header.frame_id`` names the support pivot frame, e.g.
#: ``left_toe``: the support side and pivot of the tree the plant integrates.
SUPPORT_JOINT_NAMES: Tuple[str, ...] = ('support_x', 'support_y', 'support_z', 'support_slip',
                                        'support_pivot')

#: The names of /joint_states (and /gait/exchange_state): the full state of the plant.
STATE_JOINT_NAMES: Tuple[str, ...] = JOINT_NAMES + SUPPORT_JOINT_NAMES

#: How the recorder times a message on rclpy (the embedded runtime's taps see the same sim
#: time): its log time is the stamp of the last ``/clock`` or ``/joint_states`` the plant
#: published before it.  The plant publishes, per period k: ``/clock`` (when due, or when
#: anything else precedes the state), the events and on-change messages, ``/joint_states``,
#: then the decimated topics; so everything published between the state at t_k and the one
#: at t_k+1 (the command, the exchange state, the decimated topics) is logged at t_k.
CLOCK_RULE = 'last /clock or /joint_states'

#: Topics whose messages mark simulated time for the recorder (CLOCK_RULE).
TIME_MARK_TOPICS: Tuple[str, ...] = ('/clock', '/joint_states')

#: Layout of /energy (one labelled dimension of size 1 per element) [J].
ENERGY_FIELDS: Tuple[str, ...] = (
    'input', 'viscous', 'friction', 'impact', 'stop_impact', 'constraint_work', 'stop_work',
    'potential', 'rotational', 'translational', 'mechanical', 'initial_mechanical',
    'support_pull_time', 'support_pull_impulse', 'support_pull_min_force')
#: (the last three are not energies: the rooted support's pull time [s], impulse [N s] and
#: most negative normal force [N], carried with the books so that a bag has them)

#: ``values`` keys every /gait/events status carries (others per kind: see EVENT_KINDS).
EVENT_VALUE_KEYS: Tuple[str, ...] = ('t_ns', 'side')
#: (a hybrid event of the plant also carries ``index``, its ordinal in the run)

#: /gait/events ``name`` -> (level, meaning).  Levels: diagnostic_msgs OK 0, WARN 1, ERROR 2.
EVENT_KINDS: Dict[str, Tuple[int, str]] = {
    'touchdown': (0, 'a free sole point (detail toe|heel) hit the floor (plastic impact)'),
    'liftoff': (0, 'a free sole point (detail toe|heel) left the floor'),
    'free_slip': (0, 'the contacting free foot started slipping (detail: sign)'),
    'free_stick': (0, 'the contacting free foot stuck (detail toe|heel)'),
    'support_point': (0, 'the support foot rocked onto its toe or heel (tiptoe)'),
    'support_flat': (0, 'the support foot came down flat'),
    'support_slip': (0, 'the support foot started slipping'),
    'support_stick': (0, 'the support foot stuck again'),
    'stop_hit': (0, 'a joint hit its range stop (detail: joint and limit)'),
    'stop_release': (0, 'a joint left its range stop'),
    'exchange': (0, 'support exchange: the contacting foot became the support (re-rooting)'),
    'repivot': (0, 'the flat support foot rocked onto its other sole point'),
    'fall': (2, 'the run ended in a fall (message: the reason)'),
    'simulator_failure': (2, 'the simulator failed and ended the run (message: the reason): a defect '
                             'of the simulator, not a result'),
    'support_pull': (1, 'the rooted support\'s normal force started to pull (held on the floor, '
                        'as Eq. 15 has it; simulation.support_model)'),
    'support_press': (0, 'the rooted support presses on the floor again'),
    'inconsistent_contact': (1, 'no rigid-contact mode of the free foot was consistent '
                                '(Painleve); the mode was held for the step'),
    'command_timeout': (1, 'no torque command within command_timeout_s (wall clock); the '
                           'timeout policy was applied for that control period (values: '
                           'policy, waited_s)'),
    'bad_command': (1, 'a command without 16 finite efforts was ignored'),
    'run_end': (0, 'the plant stopped (message: duration | fall | interrupted | '
                   'controller_lost; values: steps, sim_time_s); level WARN unless duration'),
}


# ----------------------------------------------------------------------------- topics


@dataclass(frozen=True)
class Topic:
    """One row of the topic table."""

    name: str
    type: str
    publishers: Tuple[str, ...]
    subscribers: Tuple[str, ...]
    rate: str                 # 'step' | 'control' | 'change' | 'event' | 'once' | 'decimated' | 'vision'
    rate_param: str           # the plant/rsp parameter that sets a decimated rate, or ''
    qos: QosProfile
    description: str
    rate_default: int = 0     # default decimation (periods) of a decimated topic

    @property
    def rate_text(self) -> str:
        return {
            'step': 'every sampling period (5 kHz)',
            'control': 'every control period (`control_period`, default 5 kHz)',
            'change': 'on change (and at start)',
            'event': 'per event',
            'once': 'once, at start',
            'decimated': f'every `{self.rate_param}` periods (default {self.rate_default}: '
                         f'{5000 / max(self.rate_default, 1):g} Hz)',
            'vision': 'ideal: with /head_pose/ground_truth (`ground_truth_decimation`, default '
                      '100 Hz); camera: the frame rate',
        }[self.rate]

    @property
    def qos_text(self) -> str:
        q = self.qos
        hist = f'keep_last {q.depth}' if q.history == 'keep_last' else 'keep_all'
        return f'{hist}, {q.reliability}, {q.durability}'


_R10 = QosProfile(depth=10)
_R100 = QosProfile(depth=100)
_LATCH = QosProfile(depth=1, durability='transient_local')

TOPICS: Tuple[Topic, ...] = (
    Topic('/clock', 'rosgraph_msgs/msg/Clock', ('plant',), ('*',), 'decimated',
          'clock_decimation', QosProfile(depth=1),
          'simulated time t_k; every node runs on it (use_sim_time) but its source, the plant, '
          'and the recorder, which records it and times messages by their stamps.  Also at every period '
          'whose state is preceded by an event or on-change message (/gait/*), and at the end '
          'of the run, so that the recorder times those (CLOCK_RULE); no node needs it '
          'faster: each /clock costs every node a take (rclpy\'s TimeSource)', 50),
    Topic('/joint_states', 'sensor_msgs/msg/JointState', ('plant',),
          ('controller', 'robot_state_publisher'), 'step', '', _R10,
          'the full state at t_k, the one message per period the controller needs: the 16 '
          'anatomical joints (JOINT_NAMES) then the 5 virtual joints of the floating root '
          '(SUPPORT_JOINT_NAMES: tree ground frame x/y/z in W [m], slip y1 [m], pivot q1 '
          '[rad]); position, velocity at t_k; effort [N m] = the input torque applied over the '
          'period that ended at t_k (ros2_control: the effort state interface; 0 at t = 0; 0 '
          'for the virtual joints); frame_id = the support pivot frame (left_toe ...). '
          'robot_state_publisher and viewers use the URDF joints and ignore the virtual ones'),
    Topic('/head_pose/ground_truth', 'geometry_msgs/msg/PoseStamped', ('plant',), ('vision',),
          'decimated', 'ground_truth_decimation', _R10,
          'true pose of psi\'s head point (`psi_point`, head_top) in `world`: position of the '
          'point, orientation of the head link (the same as the forward kinematics of '
          '/joint_states, bit for bit)', 50),
    Topic('/head_pose', 'geometry_msgs/msg/PoseWithCovarianceStamped', ('vision',),
          ('controller',), 'vision', '', _R10,
          'the head-pose measurement, stamped with the image time (ideal: the true pose of '
          'each /head_pose/ground_truth, zero covariance -- the controller takes the same pose '
          'from the state, `head_source: state`; camera: one estimate per good frame at '
          '`frame_rate_hz`, published `latency_s` after its image, covariance x y z [m] then '
          'rotation vector x y z [rad], world; the controller uses the newest, '
          '`head_source: estimate`)'),
    Topic('/head_pose/status', 'diagnostic_msgs/msg/DiagnosticStatus', ('vision',),
          ('controller',), 'event', '', _R100,
          'the vision node\'s reports: name `vision_mode` (OK, once at the first state: mode '
          'and settings as values), `frame_lost` (WARN, camera: message = reason, values t_ns '
          '= image time, n_points); the controller (`head_source: estimate`) takes the '
          'camera\'s schedule from `vision_mode` and counts a `frame_lost` as an answer'),
    Topic('/effort_controller/commands', 'std_msgs/msg/Float64MultiArray', ('controller',),
          ('plant',), 'control', '', _R10,
          'ros2_control effort command: 16 efforts [N m] in /joint_states order (layout dim '
          '"joints"); the plant holds it until the next one (zero-order hold)'),
    Topic('/tf', 'tf2_msgs/msg/TFMessage', ('plant', 'robot_state_publisher'), (),
          'decimated', 'tf_decimation', _R100,
          'world -> pelvis (plant: the floating base) and the link transforms of the URDF '
          '(robot_state_publisher, `publish_frequency`), for viewers', 50),
    Topic('/tf_static', 'tf2_msgs/msg/TFMessage', ('robot_state_publisher',), (), 'once', '',
          _LATCH, 'fixed URDF joints (the point frames: toes, heels, head points)'),
    Topic('/robot_description', 'std_msgs/msg/String', ('robot_state_publisher',), (), 'once',
          '', _LATCH, 'the URDF (biped_sim.urdf.urdf_string(model), pelvis-rooted)'),
    Topic('/gait/mode', 'std_msgs/msg/String', ('plant',), ('controller',), 'change', '',
          _LATCH,
          'contact mode at t_k, e.g. "flat-stick/air", "toe-stick/heel-slip": '
          '<support flat|toe|heel>-<stick|slip>/<free air | toe|heel|flat-stick|slip>'),
    Topic('/gait/support_side', 'std_msgs/msg/String', ('plant',), (), 'change', '', _LATCH,
          '"left" or "right": the supporting foot at t_k'),
    Topic('/gait/events', 'diagnostic_msgs/msg/DiagnosticStatus', ('plant',), ('controller',),
          'event', '', _R100,
          'one status per hybrid event / plant report: name = kind (EVENT_KINDS), message = '
          'detail, hardware_id = "plant", values t_ns (exact event time), side, ...'),
    Topic('/gait/footstep', 'geometry_msgs/msg/PointStamped', ('plant',), (),
          'event', '', _R100,
          'support foot placements: the initial support at t = 0, then one per support '
          'exchange stamped with the exchange time; point = the new support ankle in world '
          '(point.y exactly the step-length reference; steps = messages - 1)'),
    Topic('/gait/exchange_state', 'sensor_msgs/msg/JointState', ('plant',), ('controller',),
          'event', '', _R10,
          'the state at a support exchange, before re-rooting (JOINT_NAMES + '
          'SUPPORT_JOINT_NAMES; frame_id = the old support pivot frame), stamped with the '
          'exchange time: the controller restarts psi\'s reference slide from it'),
    Topic('/contact/left_foot', 'geometry_msgs/msg/WrenchStamped', ('plant',), (),
          'decimated', 'contact_decimation', _R10,
          'ground reaction force on the left foot [N], world axes (torque not modelled: 0), '
          'as solved at the start of the period stamped', 10),
    Topic('/contact/right_foot', 'geometry_msgs/msg/WrenchStamped', ('plant',), (),
          'decimated', 'contact_decimation', _R10,
          'ground reaction force on the right foot [N], world axes (as /contact/left_foot)', 10),
    Topic('/energy', 'std_msgs/msg/Float64MultiArray', ('plant',), (), 'decimated',
          'energy_decimation', _R10,
          'energy books at t_k [J] (ENERGY_FIELDS, one labelled dim each) and always at the '
          'end of the run (the link energies cost 2.5 ms of Python kinematics each: 10 Hz)', 500),
)

TOPIC_BY_NAME: Dict[str, Topic] = {t.name: t for t in TOPICS}

#: The command topic (ros2_control convention: /<controller>/commands).
COMMAND_TOPIC = '/effort_controller/commands'

#: rclpy: the lockstep's two per-period topics reach the recorder in batches, one topic per
#: source (``batch_topic``), instead of as a second reader of each message: Fast DDS delivers
#: every message once per matched reader inside ``publish``, on the lockstep's critical path
#: (a third reader alone takes a bare ping-pong to 0.65-0.87 of itself).  The batches are
#: plumbing, never recorded; the embedded runtime records the topics themselves.
LOCKSTEP_TOPICS: Tuple[str, ...] = ('/joint_states', COMMAND_TOPIC)
#: ... and so do the contact forces (500 Hz, no reader in the graph but the recorder: as a
#: reader it cost the plant two deliveries every 10 periods, just when the command is due)
CONTACT_TOPICS: Tuple[str, ...] = ('/contact/left_foot', '/contact/right_foot')
BATCHED_TOPICS: Tuple[str, ...] = LOCKSTEP_TOPICS + CONTACT_TOPICS
BATCH_TYPE = 'std_msgs/msg/UInt8MultiArray'
BATCH_PREFIX = '/vla_biped/batch'
#: messages per batch (0.01 s of states at 5 kHz)
BATCH_EVERY = 50
BATCH_QOS = QosProfile(depth=1, history='keep_all')


def batch_topic(name: str) -> str:
    """The batch topic of batched topic ``name`` (``/vla_biped/batch/joint_states``)."""
    if name not in BATCHED_TOPICS:
        raise KeyError(f'{name} is not a batched topic {BATCHED_TOPICS}')
    return BATCH_PREFIX + name


#: KEEP_LAST depth of every writer of a volatile topic: a reliable reader that falls behind
#: (the recorder, on loaded cores) has this many samples of slack before the writer would
#: overwrite one it has not acknowledged (1000 periods = 0.2 s at 5 kHz)
WRITER_DEPTH = 1000


def writer_qos(t: 'Topic') -> QosProfile:
    """The QoS a node publishes ``t`` with: the table's, with :data:`WRITER_DEPTH` history
    (latched topics keep theirs)."""
    q = t.qos
    if q.durability == 'transient_local' or q.history == 'keep_all':
        return q
    return QosProfile(depth=max(q.depth, WRITER_DEPTH), history=q.history,
                      reliability=q.reliability, durability=q.durability)


def topic(name: str) -> Topic:
    return TOPIC_BY_NAME[name]


def published_by(node: str) -> Tuple[Topic, ...]:
    return tuple(t for t in TOPICS if node in t.publishers)


def subscribed_by(node: str) -> Tuple[Topic, ...]:
    return tuple(t for t in TOPICS if node in t.subscribers)


def recorded() -> Dict[str, Tuple[str, QosProfile]]:
    """``{name: (type, qos)}`` of every topic, for :class:`~vla_biped.ros.recorder.BagRecorder`."""
    return {t.name: (t.type, t.qos) for t in TOPICS}


def frame_of(side: str, pivot: str) -> str:
    """The support pivot frame name (``left_toe`` ...)."""
    return f'{side}_{pivot}'


def parse_frame(frame_id: str) -> Tuple[str, str]:
    """(side, pivot) of a support pivot frame name."""
    side, _, pivot = frame_id.partition('_')
    if side not in ('left', 'right') or pivot not in ('toe', 'heel'):
        raise ValueError(f'not a support pivot frame: {frame_id!r}')
    return side, pivot


# ---------------------------------------------------------------------------- docs


def _cell(text: str) -> str:
    return text.replace('|', '\\|')


def markdown() -> str:
    """The text of ``docs/topics.md`` (generated; a test keeps the file in sync)."""
    out = ['# Topics of the node graph', '',
           '<!-- Generated from vla_biped/nodes/topics.py by '
           '`python -m vla_biped.nodes.topics > docs/topics.md`; do not edit by hand. -->', '',
           'The same node classes run as separate rclpy processes (`biped launch`, `ros2 run '
           'vla_biped <node>`, `ros2 launch vla_biped walk.launch.py`) and in one process on '
           'the embedded lockstep runtime (`biped walk --graph`, `vla_biped.nodes.graph.run_graph`), '
           'which writes the same bag (topics, types, log times, decoded messages); `biped walk` '
           'writes that bag too, from the compiled loop (as it runs), by driving the plant node\'s '
           'publishing over the loop\'s trace (`vla_biped.nodes.loop_bag`). All stamps '
           'and bag log times are simulated time in integer ns. Rates assume the paper\'s '
           'sampling time T = 0.2 ms (5 kHz); decimations are plant parameters '
           '(config/params.yaml).', '',
           '## Rates: what is on the critical path', '',
           'Per sampling period the lockstep waits for one state message and one command: '
           'the plant\'s `/joint_states` (the 16 joints, then the floating root\'s 5 virtual '
           'joints; frame_id the support pivot frame) and the controller\'s '
           '`/effort_controller/commands`. The controller takes the head point from the state '
           '(`head_source: state`, the default: ideal vision, the paper\'s head pose "given '
           'directly"; the same torques, bit for bit, as with the measurement), so the vision '
           'node is off the critical path. Everything else is decimated -- `/clock` 100 Hz '
           '(`clock_decimation` 50), `/head_pose/ground_truth` and so the ideal `/head_pose` '
           '100 Hz (`ground_truth_decimation` 50), `/tf` 100 Hz, `/contact/*` 500 Hz, '
           '`/energy` 10 Hz -- or sent on change / per event. `head_source: vision` waits '
           'for the vision node\'s `/head_pose` of every state instead (three hops: set '
           '`plant:ground_truth_decimation:=1`). Camera vision: the vision node takes '
           '`/joint_states` (the camera sees the true head pose of every state, by the '
           'plant\'s kinematics) and the controller uses the newest estimate '
           '(`head_source: estimate`): an estimate counts from the period after its release, and '
           'before commanding a state the controller waits until the vision node has answered '
           'every image released before it (an estimate, or a `frame_lost` report), so the run '
           'over DDS is the embedded one.', '',
           f'QoS: every writer of a volatile topic keeps the last {WRITER_DEPTH} samples '
           '(`topics.writer_qos`), so a reliable reader that falls behind (the recorder, on '
           'loaded cores) has 0.2 s of slack before a sample could be overwritten unacknowledged; '
           'the recorder subscribes reliable KEEP_ALL. The QoS column is what subscribers ask '
           'and what the bag records as offered.', '',
           '## Nodes', '', '| node | role |', '|---|---|']
    for n in NODES:
        out.append(f'| `{n}` | {NODE_ROLES[n]} |')
    out += ['', '## Topics', '',
            '| topic | type | publisher | subscribers | rate | QoS | content |',
            '|---|---|---|---|---|---|---|']
    for t in TOPICS:
        subs = ', '.join(t.subscribers) if t.subscribers and t.subscribers != ('*',) \
            else ('every node' if t.subscribers == ('*',) else '(recorder, viewers)')
        out.append(f'| `{t.name}` | `{t.type}` | {", ".join(t.publishers)} | {subs} | '
                   f'{t.rate_text} | {t.qos_text} | {_cell(t.description)} |')
    out += ['', 'Every topic is recorded (the recorder subscribes to all of them; on rclpy '
            '`/joint_states`, `/effort_controller/commands` and `/contact/*` through their '
            'batches, below).', '',
            '**Batches of the lockstep for the recorder (rclpy).** Fast DDS delivers a message '
            'once per matched reader inside `publish`, so a recorder reading the two per-period '
            'topics costs the lockstep\'s critical path a delivery per message (a third reader '
            'alone takes a bare ping-pong to 0.65-0.87 of itself). So the plant and the '
            'controller also send the CDR of each state and command they publish, with its log '
            'time (the state\'s stamp; for a command the stamp of the state it answers) and, for '
            'a state, the plant\'s wall time just after the publish (the recorder\'s time mark), '
            f'in batches of {BATCH_EVERY} ({", ".join(f"`{batch_topic(n)}`" for n in LOCKSTEP_TOPICS)}: '
            f'`{BATCH_TYPE}`, reliable KEEP_ALL; `vla_biped.nodes.wire.batch_cdr`) and at the end '
            'of the run. The plant does the same with the contact forces (`/contact/*`, 500 Hz: '
            'the graph has no other reader of them, and as their reader the recorder cost the '
            'plant two deliveries every 10 periods, when the command is due; '
            f'{", ".join(f"`{batch_topic(n)}`" for n in CONTACT_TOPICS)}, log time = the state '
            'they follow). The recorder writes those bytes, and subscribes to the topics '
            'themselves only with `recorder:lockstep_batches:=false` (a graph whose writers send '
            'no batches; the same bag, as tested). The batch topics are plumbing: never recorded, '
            'and absent on the embedded runtime, whose recorder taps every message.', '',
            '## Layouts', '',
            f'* `/joint_states` and `/gait/exchange_state` names (STATE_JOINT_NAMES): '
            f'{", ".join(STATE_JOINT_NAMES)}; `/effort_controller/commands` the first 16 '
            f'({", ".join(JOINT_NAMES)}). The last 5 are the virtual joints of the floating '
            'root (not in the URDF: robot_state_publisher and Foxglove ignore them); a bag of '
            'the previous layout (16 names, the root on `/support/joint_states`, the ground '
            'truth every period) is still read by `biped analyze`.',
            f'* `/energy` dims (label, size 1, stride 1), in order: {", ".join(ENERGY_FIELDS)}. '
            '`mechanical` = E_Q = potential + rotational + translational (Eqs. 27-30); '
            '`input` = E_input (Eq. 25); the residual of the books is '
            '`input - (mechanical - initial_mechanical) - (viscous + friction + impact + '
            'stop_impact - constraint_work - stop_work)`.',
            '* `/gait/events` kinds (name, level, meaning):', '']
    lv = {0: 'OK', 1: 'WARN', 2: 'ERROR'}
    for k, (level, text) in EVENT_KINDS.items():
        out.append(f'  * `{k}` ({lv[level]}): {text}')
    out += ['', '## Lockstep and time', '',
            '* The plant publishes the state at t_k -- `/clock` when due (every '
            '`clock_decimation` periods) or when anything else precedes the state, then the '
            'events, footsteps, support side and gait mode (the controller reads them before '
            'the state), then `/joint_states`, then the decimated topics -- and, '
            'at a control instant (t_k a multiple of `control_period`), waits for the '
            'controller\'s command before it integrates [t_k, t_k+1); between control instants '
            'it holds the last command (zero-order hold). The controller answers each '
            '`/joint_states` (with `head_source: vision` also the `/head_pose` of its stamp).',
            '* If no command comes within `command_timeout_s` of wall-clock time, the plant '
            'applies `timeout_policy` (`zero`: zero torque, `hold`: the last command) for '
            'that control period, reports a `command_timeout` event (WARN) and goes on; after '
            '`max_missed_commands` consecutive timeouts it ends the run (`run_end` '
            '`controller_lost`). On the embedded runtime a missing command is detected when '
            'the graph is idle (nothing left to deliver can bring it), without waiting.',
            '* Float64MultiArray has no stamp: a command that arrives after its period timed '
            'out would be taken for the next period (rclpy only; every timeout is reported, '
            'so such a run is flagged).',
            '',
            '## Start handshake (rclpy)', '',
            '* The controller loads its compiled code, then waits until its command writer is '
            'matched by the plant and its command or batch writer by the recorder, and only '
            'then subscribes to the state; '
            'the vision node likewise for `/head_pose` and `/head_pose/status`. The plant loads '
            'its compiled code and starts t = 0 only when each of its writers is matched by '
            'every subscriber of its topic among `wait_for` (default controller, vision, '
            'recorder; `[none]`: do not wait) and by every subscription the graph shows on it '
            '(after `startup_timeout_s` it starts anyway, with a warning naming what is '
            'missing). So the first period is as deterministic as the rest and the recorder '
            'misses nothing.',
            '* The recorder writes each message at the sim time of its publication: the stamp '
            'of the last `/clock` or `/joint_states` the plant published before it (DDS source '
            'timestamps; a state\'s from its batch entry, the plant\'s wall time just after '
            'publishing it; written once both have delivered a later one; the plant '
            'publishes a `/clock` before any event or on-change message of a period, and waits '
            'for the command), so the command, the exchange state and the decimated topics of '
            'period k are logged at t_k, as on the embedded runtime. The vision node is off the '
            'lockstep, so its messages are logged at the state they answer: ideal `/head_pose` '
            'at its stamp, a camera estimate or `frame_lost` at the release instant of its '
            'image (`latency_s` later, on the period grid), `vision_mode` at its `t_ns`. On SIGINT / '
            'SIGTERM it takes what is still in flight (until 0.3 s without a message), then '
            'finishes the bag; the plant, interrupted, publishes `run_end interrupted` and the '
            'final `/energy` and waits until its readers acknowledged them.',
            '',
            '## Reproducing the walk summary from the bag', '',
            'Everything `biped_control.summary.summarize` uses is recorded at full rate or as '
            'events: the state (`/joint_states` gives q and q_dot of the tree exactly: tree '
            'angle = sign * anatomical angle, the floating root from its virtual joints and '
            'frame_id; forward kinematics gives head/waist heights and the pelvis y, to the '
            'bit of the plant\'s log), the power sum_i tau_i q_dot_i of period k '
            '(efforts of the /joint_states at t_k+1 times the velocities at t_k), gait mode '
            'codes (`/gait/mode` on change), support side, footsteps (step count, step '
            'lengths, exchange times), slip events, the fall time and reason (`/gait/events` '
            '`fall`), the final time (last `/clock` = last state) and the energy books at the end '
            '(last `/energy`).', '']
    return '\n'.join(out)


if __name__ == '__main__':  # pragma: no cover
    print(markdown(), end='')
