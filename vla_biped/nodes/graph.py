"""The node graph on the embedded runtime: what ``biped walk`` runs where ROS 2 is absent.

:func:`run_graph` builds one :class:`~vla_biped.ros.runtime.EmbeddedContext` holding the
nodes of the launch file -- ``robot_state_publisher`` (a stand-in of the ROS 2 package,
:class:`RobotStatePublisher`), ``vision``, ``controller``, ``plant`` and ``recorder`` (the
bag; it taps every publication, so it sees each message with the sim time of its
publication and none can be dropped by a queue) --
and spins it until the plant ends the run.  Everything is single-threaded and driven by
message flow (lockstep), so a run is reproducible bit for bit, and with the controller
acting every sampling period it gives exactly the results of the in-process loop
(``biped_control.loop.ClosedLoop``): the plant node advances with ``Plant.step`` and logs
with ``log_step``, the controller node calls ``combined_torque_k`` with the same inputs.

Usage (what ``biped walk`` calls)::

    summary, res = run_graph(model, params, duration_ns, out_dir, case=4,
                             progress=cb, stop_requested=lambda: flag.stop)
    write_outputs(out_dir, summary, res)      # res.plant / res.log like a LoopResult

or :func:`walk_graph` (a :class:`biped_control.walk.WalkSpec`, as ``run_walk``).  The bag is
``out_dir/bag`` (replaced if it is a previous bag).  Ctrl-C / SIGTERM (or
``stop_requested()``) end the run at the next period: the plant reports ``run_end
interrupted``, the bag is finished and the summary says ``interrupted: true`` with a note.
"""

from __future__ import annotations

import math
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np

from biped_control.loop import LoopResult
from biped_control.params import ControlParams, control_params
from biped_control.summary import summarize
from biped_sim.frames import quat_axis_angle
from biped_sim.model import Model, model_from_config
from biped_sim.model_text import MODEL_KEY, model_yaml
from vla_biped.ros import RosRuntimeError
from vla_biped.ros.runtime import EmbeddedContext, NodeBase
from biped_sim.urdf import urdf_string

from . import topics as T
from .controller_node import ControllerNode, control_overrides
from .plant_node import PlantNode
from .recorder_node import RecorderNode, parse_urdf_joints
from .vision_node import VisionNode
from .wire import Wire

BAG_NAME = 'bag'


def default_params_file() -> Optional[Path]:
    """The package's ``config/params.yaml`` (source tree, or installed under share/)."""
    import os
    import sys

    here = Path(__file__).resolve().parent.parent.parent / 'config' / 'params.yaml'
    if here.is_file():
        return here
    for prefix in (sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        if prefix:
            cand = Path(prefix) / 'share' / 'vla_biped' / 'config' / 'params.yaml'
            if cand.is_file():
                return cand
    return None


# ------------------------------------------------------------ robot_state_publisher


class RobotStatePublisher(NodeBase):
    """Embedded stand-in of ROS 2's ``robot_state_publisher`` (same node name, topics and
    parameters ``robot_description`` and ``publish_frequency``): publishes the URDF on
    ``/robot_description`` and its fixed joints on ``/tf_static`` (transient local) at
    :meth:`start`, and the parent -> child transform of every moving joint from
    ``/joint_states`` on ``/tf``, at most ``publish_frequency`` times per simulated second
    (on the grid of that period), stamped with the joint state's stamp."""

    def __init__(self, *, node_name: str = 'robot_state_publisher', **kwargs):
        super().__init__(node_name, **kwargs)
        self.urdf = self.declare_parameter('robot_description', '').value
        freq = self.declare_parameter('publish_frequency', 20.0).value
        if not self.urdf:
            raise RosRuntimeError(f"{self.get_fully_qualified_name()}: parameter "
                                  "'robot_description' (the URDF) is empty")
        self.period_ns = int(round(1e9 / freq)) if freq > 0 else 0
        self.wire = Wire(self.runtime)
        self._pub = {t.name: self.create_publisher(t.type, t.name, t.qos)
                     for t in T.published_by('robot_state_publisher')}
        js = T.topic('/joint_states')
        self.create_subscription(js.type, js.name, self._on_joint_states, js.qos)
        self.moving, self.fixed = parse_urdf_joints(self.urdf)
        self._next_ns = 0
        self._index: Optional[Dict[str, int]] = None

    def start(self):
        self._pub['/robot_description'].publish(self.wire.string(self.urdf))
        self._pub['/tf_static'].publish(self.wire.tf(
            [(0, j['parent'], j['child'], j['xyz'], (0.0, 0.0, 0.0, 1.0)) for j in self.fixed]))

    def due(self, t_ns: int) -> bool:
        """Whether a joint state stamped ``t_ns`` is published on ``/tf``."""
        return t_ns >= self._next_ns

    def _on_joint_states(self, msg):
        st = msg.header.stamp
        t = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        if not self.due(t):
            return
        self._next_ns = (t // self.period_ns + 1) * self.period_ns if self.period_ns else t + 1
        if self._index is None or len(self._index) != len(msg.name):
            self._index = {n: i for i, n in enumerate(msg.name)}
        pos = msg.position
        out = []
        for j in self.moving:
            i = self._index.get(j['name'])
            if i is None:
                continue
            out.append((t, j['parent'], j['child'], j['xyz'], quat_axis_angle(j['axis'], pos[i])))
        self._pub['/tf'].publish(self.wire.tf(out))


# ------------------------------------------------------------------------ the runner


@dataclass
class GraphResult(LoopResult):
    """A :class:`~biped_control.loop.LoopResult` (plant, log, interrupted) plus what the node
    graph adds."""
    bag: Optional[Path] = None
    notes: List[str] = field(default_factory=list)
    end_reason: Optional[str] = None
    command_timeouts: int = 0
    nodes: List[str] = field(default_factory=list)
    topics: Dict[str, str] = field(default_factory=dict)
    message_counts: Dict[str, int] = field(default_factory=dict)
    torques: Optional[np.ndarray] = None
    wall_time_s: float = 0.0


class _Signals:
    """SIGINT/SIGTERM set a flag during the run (main thread only); a second one raises
    KeyboardInterrupt.  The previous handlers come back afterwards."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: Optional[int] = None
        self._old = {}

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _prepare_bag_dir(path: Path) -> Path:
    if path.exists():
        entries = list(path.iterdir()) if path.is_dir() else None
        if entries is None or any(not (e.name == 'metadata.yaml' or e.suffix == '.mcap')
                                  for e in entries):
            raise RosRuntimeError(f'{path} exists and is not a bag of a previous run; '
                                  'refusing to replace it')
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def graph_context(params_file=None, ros_args: Optional[List[str]] = None) -> EmbeddedContext:
    """The embedded context of a run: ``params_file`` (None: the package's
    ``config/params.yaml``, as the launch file; False: none) and more global ``ros_args``."""
    if params_file is None:
        params_file = default_params_file()
    args = ['--ros-args', '--params-file', str(params_file)] if params_file else []
    return EmbeddedContext(args + list(ros_args or []))


def bag_custom_data(model: Model, params: ControlParams, *, case, duration_s: float) -> dict:
    """The bag metadata of a run (rosbag2 custom_data; the model file as an MCAP record)."""
    return {'vla_biped.case': str(case), 'vla_biped.duration_s': repr(duration_s),
            'vla_biped.kpz': repr(params.kp[2]), 'vla_biped.d': repr(params.d),
            MODEL_KEY: model_yaml(model.config)}


def run_graph(model: Model, params: ControlParams, duration_ns: int, out_dir=None,
              record: bool = True, *, case=None, duration_s: Optional[float] = None,
              progress: Optional[Callable[[int], None]] = None,
              stop_requested: Optional[Callable[[], bool]] = None,
              params_file=None, ros_args: Optional[List[str]] = None,
              control_period_s: Optional[float] = None,
              plant_parameters: Optional[dict] = None, node_classes: Optional[dict] = None,
              handle_signals: bool = True, keep_torques: bool = False,
              bag_name: str = BAG_NAME, vision=None):
    """Run the node graph for ``duration_ns`` of simulated time; returns
    ``(summary, GraphResult)`` like ``biped_control.walk.run_walk``.

    ``params`` become the controller node's parameters (they win over any file or rule);
    ``params_file``: a ROS 2 params file for every other parameter (default: the package's
    ``config/params.yaml``, as the launch file; ``False``: none, the declared defaults);
    ``ros_args``: more global arguments (``['--ros-args', '-p', 'plant:tf_decimation:=10']``);
    ``control_period_s``: the controller's period (default: the sampling time);
    ``plant_parameters``: overrides for the plant node;
    ``node_classes``: replace node classes by name (fault injection in tests);
    ``vision``: a :class:`biped_vision.simulated.VisionSettings` (default ideal; camera: the
    vision node's camera mode and the controller's ``head_source: estimate``);
    ``record``: write the bag ``out_dir/bag_name``; ``keep_torques``: the torque of every
    period in ``result.torques`` (tree order); ``handle_signals``: SIGINT/SIGTERM end the
    run gracefully (pass False when the caller's own handler feeds ``stop_requested``; a
    KeyboardInterrupt is also caught).  ``summary`` is ``summarize``'s dict (plus ``notes``
    when the run was interrupted or commands timed out); the wall time is that of the loop.
    """
    duration_ns = int(duration_ns)
    duration_s = duration_ns / 1e9 if duration_s is None else duration_s
    classes = {'recorder': RecorderNode, 'robot_state_publisher': RobotStatePublisher,
               'vision': VisionNode, 'controller': ControllerNode, 'plant': PlantNode}
    classes.update(node_classes or {})
    bag_path = None
    if record:
        if out_dir is None:
            raise RosRuntimeError('run_graph: record=True needs an out_dir for the bag')
        bag_path = _prepare_bag_dir(Path(out_dir) / bag_name)
    ctx = graph_context(params_file, ros_args)
    common = {}
    if control_period_s is not None:
        common['control_period'] = float(control_period_s)
    plant_ov = dict(common, duration_s=duration_ns / 1e9, psi_point=params.psi_point)
    plant_ov.update(plant_parameters or {})
    ctrl_ov = dict(common, **control_overrides(params))
    vision_ov = {}
    if vision is not None and vision.camera:
        vision.validate(dt_ns=int(model.config.sampling_time_ns))
        vision_ov = {'mode': 'camera', 'pixel_noise_px': float(vision.pixel_noise_px),
                     'frame_rate_hz': float(vision.frame_rate_hz),
                     'latency_s': float(vision.latency_s), 'seed': int(vision.seed),
                     'target': vision.target, 'psi_point': params.psi_point}
        ctrl_ov.update(head_source='estimate', estimate_policy=vision.policy)
    nodes: Dict[str, NodeBase] = {}
    notes: List[str] = []
    interrupted = False
    rec = None
    wall = 0.0
    try:
        rsp = nodes['robot_state_publisher'] = classes['robot_state_publisher'](
            context=ctx, parameter_overrides={'robot_description': urdf_string(model)})
        nodes['vision'] = classes['vision'](context=ctx, model=model,
                                            parameter_overrides=vision_ov)
        nodes['controller'] = classes['controller'](context=ctx, model=model,
                                                    parameter_overrides=ctrl_ov)
        plant = nodes['plant'] = classes['plant'](context=ctx, model=model,
                                                  keep_torques=keep_torques,
                                                  parameter_overrides=plant_ov)
        if record:   # last: a bad parameter of another node leaves no empty bag behind
            rec = nodes['recorder'] = classes['recorder'](
                context=ctx, parameter_overrides={'bag_path': str(bag_path)},
                custom_data=bag_custom_data(model, params, case=case, duration_s=duration_s))
        node_names = ctx.node_names()
        topic_list = ctx.topic_list()
        dt = plant.dt_ns
        next_progress = 5000 * dt
        t0 = time.perf_counter()
        with _Signals(handle_signals) as sig:
            try:
                rsp.start()
                plant.start()
                spins = 0
                while not plant.finished:
                    spins += 1
                    if not spins & 63 and (sig.signum is not None or (
                            stop_requested is not None and stop_requested())):
                        interrupted = True
                        break
                    if ctx.spin_once() == 0:
                        if plant.waiting:
                            plant.command_timeout(0.0)   # idle graph: it can never come
                        elif not plant.finished:
                            raise RosRuntimeError(
                                f'the node graph stalled at t = {plant.t_ns} ns')
                    if progress is not None and plant.t_ns >= next_progress:
                        next_progress = (plant.t_ns // (5000 * dt) + 1) * 5000 * dt
                        progress(plant.t_ns)
                if sig.signum is not None:
                    interrupted = True
            except KeyboardInterrupt:
                interrupted = True
            if interrupted:
                why = ({signal.SIGINT: 'SIGINT', signal.SIGTERM: 'SIGTERM'}.get(sig.signum)
                       if sig.signum is not None else 'stop requested')
                plant.end_run('interrupted')
                notes.append(f'interrupted ({why}) at t = {plant.t_ns * 1e-9:.4f} s of '
                             f'{duration_s:g} s; the bag and the results cover the run up to '
                             'then')
            ctx.spin_until_idle()
        wall = time.perf_counter() - t0
        if progress is not None:
            progress(plant.t_ns)
    finally:
        if rec is not None:
            rec.close()
        counts = rec.message_counts if rec is not None else {}
        ctx.shutdown()
    if plant.command_timeouts:
        first = plant.timeout_log[0][0] * 1e-9
        notes.append(f'{plant.command_timeouts} command timeout(s) from t = {first:.4f} s: the '
                     f'plant applied the {plant.timeout_policy!r} policy'
                     + ('; the run ended: controller lost' if plant.end_reason == 'controller_lost'
                        else ''))
    log = plant.log_rows()
    summary = summarize(plant.plant, log, case=case, kpz=params.kp[2], d=params.d,
                        duration_s=duration_s, wall_time_s=wall, interrupted=interrupted)
    vnode = nodes.get('vision')
    vstats = getattr(vnode, 'vision', None)   # None: ideal (or a stand-in node in a test)
    summary['vision'] = vstats.stats() if vstats is not None else {'mode': 'ideal'}
    if vstats is not None:
        summary['vision']['policy'] = nodes['controller'].estimate_policy
    if notes:
        summary['notes'] = list(notes)
    res = GraphResult(plant=plant.plant, log=log, interrupted=interrupted, bag=bag_path,
                      notes=notes, end_reason=plant.end_reason,
                      command_timeouts=plant.command_timeouts, nodes=node_names,
                      topics=topic_list, message_counts=counts,
                      torques=np.array(plant.applied_torques) if keep_torques else None,
                      wall_time_s=wall, vision=summary['vision'])
    return summary, res


def walk_graph(spec, *, cfg=None, out_dir=None, record: bool = True, progress=None,
               stop_requested=None, **kwargs):
    """``run_walk`` through the node graph: (summary, GraphResult) of a WalkSpec."""
    from biped_sim.config import load_model

    cfg = cfg if cfg is not None else load_model(spec.config)
    model = model_from_config(cfg)
    params = control_params(cfg, case=spec.case, kpz=spec.kpz, d=spec.d)
    kwargs.setdefault('vision', getattr(spec, 'vision', None))
    return run_graph(model, params, int(round(spec.duration_s * 1e9)), out_dir, record,
                     case=spec.case, duration_s=spec.duration_s, progress=progress,
                     stop_requested=stop_requested, **kwargs)


def graph_real_time_factor(model: Model, duration_s: float = 2.0, *, case: int = 4,
                           params: Optional[ControlParams] = None, record: bool = True) -> float:
    """Simulated seconds per wall second of the full node graph (with recording, in a
    temporary directory) on the embedded runtime, for a paper case (or ``params``)."""
    params = params if params is not None else control_params(model.config, case=case)
    with tempfile.TemporaryDirectory(prefix='vla_biped_bench_') as tmp:
        summary, res = run_graph(model, params, int(round(duration_s * 1e9)), tmp, record,
                                 case=case, handle_signals=False)
    sim = summary['simulated_time_s']
    return sim / res.wall_time_s if res.wall_time_s > 0 else math.inf


def graph_bench(model: Model, quick: bool = False, *, case: int = 4) -> dict:
    """``biped bench`` figures of the node graph: its real-time factor with recording and,
    on the same case and duration, the in-process loop's, for comparison."""
    from biped_control.walk import WalkSpec, run_walk

    dur = 2.0 if quick else 10.0
    params = control_params(model.config, case=case)
    graph_real_time_factor(model, 0.02, case=case)            # load the compiled code
    rtf = graph_real_time_factor(model, dur, case=case, params=params)
    s, _ = run_walk(WalkSpec(case=case, duration_s=dur), cfg=model.config)   # loading not timed
    return {'graph_real_time_factor': round(rtf, 3), 'graph_simulated_s': round(s['simulated_time_s'], 4),
            'graph_in_process_real_time_factor': round(s['real_time_factor'], 3)
            if s['real_time_factor'] else None, 'graph_duration_s': dur}


__all__ = ['run_graph', 'walk_graph', 'graph_real_time_factor', 'graph_bench', 'GraphResult',
           'RobotStatePublisher', 'BAG_NAME']
