"""The bag of a compiled closed-loop run: what ``biped walk`` records, at the loop's speed.

The in-process loop (``biped_control.loop.ClosedLoop``, ``trace=True``) gives exactly the
node graph's run (``vla_biped.nodes.graph.run_graph``: the same states, torques, events and
books, bit for bit), but none of its messages.  :func:`write_loop_bag` writes them
afterwards: it builds the graph's embedded context with the real ``robot_state_publisher``
stand-in, ``vision`` (ideal), ``plant`` and ``recorder`` nodes from the same params file,
and in place of the plant's live :class:`~biped_sim.plant.Plant` hands the plant node a
:class:`TracedPlant` -- the loop's state at t_k, read from its log and trace -- so that the
plant node's own publishing code (``PlantNode._publish_state``, ``_on_exchange``) sends the
messages of every state; the controller's command of each period is the loop's torque in
``/joint_states`` order, as the controller node sends it.  The vision node and
robot_state_publisher answer them as in the graph, and the recorder taps them at the same
simulated times.  So the bag has the same topics, types, log times and decoded messages as
the graph's (tested message for message), while the physics ran compiled.

Ideal vision and a controller acting every sampling period only (``biped walk``'s runs); the
camera's messages come from the vision node running in the graph.

Usage::

    loop = ClosedLoop(model, params, duration_ns=..., trace=True, book_every=energy_decimation)
    res = loop.run()
    bag = write_loop_bag(res, params=params, bag_path=out / 'bag', case=4, duration_s=30.0)
"""

from __future__ import annotations

import bisect
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np

from biped_control.loop import TR_F, TR_QD, TR_TAU, LoopResult
from biped_control.params import ControlParams, control_params
from biped_control.walk import WalkSpec, run_walk
from biped_sim import kernel as K
from biped_sim.energy import link_energies
from biped_sim.kinematics import point_position
from biped_sim.model import Model
from biped_sim.log import L_MODE, L_PIVTOE, L_Q, L_ROOT, L_SIDE, mode_name
from biped_sim.tree import Root
from biped_sim.urdf import urdf_string
from vla_biped.ros import RosRuntimeError
from vla_biped.ros.runtime import NodeBase

from . import topics as T
from .controller_node import _CMD_DIMS
from .graph import RobotStatePublisher, _prepare_bag_dir, bag_custom_data, graph_context
from .plant_node import PlantNode
from .recorder_node import RecorderNode
from .vision_node import VisionNode
from .wire import Wire

#: what ``energy_decimation`` the loop must keep the books at (the plant node's default)
DEFAULT_BOOK_EVERY = T.topic('/energy').rate_default


class _Prefix:
    """The first ``n`` items of a list (the plant's events or footsteps as of state t_k)."""

    __slots__ = ('items', 'n')

    def __init__(self, items: list):
        self.items, self.n = items, 0

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if not 0 <= i < self.n:
            raise IndexError(i)
        return self.items[i]


class _Mode:
    __slots__ = ('name',)

    def __init__(self, name: str):
        self.name = name


class _Snapshot:
    """What the plant node's ``_on_exchange`` reads of the plant before a re-rooting."""

    def __init__(self, model, ex):
        self.root, self.tree = ex.root, model.tree(ex.root)
        self.q, self.qd, self.W_p_root = ex.q, ex.qd, ex.W_p_root


class TracedPlant:
    """The loop's plant as it was at the state t_k, read-only, with the attributes the plant
    node publishes from (those of :class:`biped_sim.plant.Plant`): :meth:`at` moves it to
    state ``k`` (0 .. periods; the last is the plant's final state).  Energy books exist at
    the states the trace kept them (``LoopTrace.books``); asking for others is an error."""

    def __init__(self, res: LoopResult):
        if res.trace is None:
            raise RosRuntimeError('write_loop_bag needs a run of ClosedLoop(trace=True)')
        pl = self._plant = res.plant
        self.model = pl.model
        self.dt_ns = pl.dt_ns
        self._log, self._tr = res.log, res.trace
        self.periods = len(res.log)
        self.events = _Prefix(pl.events)
        self.support_positions = _Prefix(pl.support_positions)
        self.exchange_times_ns = pl.exchange_times_ns
        self.E_Q0 = pl.E_Q0
        self.steps = pl.steps
        #: (log side, log pivot-is-toe) -> (root, tree, packed tree)
        self._roots: Dict[tuple, tuple] = {}
        # footsteps published by state k: the initial one and one per exchange of a period < k
        self._ex_period = [x.period_t_ns for x in res.trace.exchanges]
        self._state_events = res.trace.state_events.tolist()
        self.k = -1

    def _root_of(self, key: tuple, root: Optional[Root] = None) -> tuple:
        hit = self._roots.get(key)
        if hit is None:
            if root is None:
                root = Root('right' if key[0] else 'left', 'toe' if key[1] else 'heel')
            tree = self.model.tree(root)
            hit = self._roots[key] = (root, tree, K.pack(tree))
        return hit

    def at(self, k: int) -> 'TracedPlant':
        self.k = k
        self.t_ns = t = k * self.dt_ns
        if k < self.periods:
            row = self._log[k]
            self.root, self.tree, self.kt = self._root_of((row[L_SIDE], row[L_PIVTOE]))
            self.q = row[L_Q:L_Q + 18]
            self.W_p_root = row[L_ROOT:L_ROOT + 3]
            self.qd = self._tr.rows[k, TR_QD:TR_QD + 18]
            self._code = int(row[L_MODE])
        else:
            pl = self._plant
            self.root, self.tree, self.kt = self._root_of(
                (float(pl.root.side == 'right'), float(pl.root.pivot == 'toe')), pl.root)
            self.q, self.qd, self.W_p_root = pl.q, pl.qd, pl.W_p_root
            self._code = None
        self.events.n = self._state_events[k]
        self.support_positions.n = 1 + bisect.bisect_left(self._ex_period, t)
        return self

    # what PlantNode reads
    def mode_key(self):
        return self.mode_code(), self.root.pivot

    def mode_code(self) -> int:
        if self._code is None:
            return _final_code(self._plant)
        return self._code

    def gait_mode(self):
        return _Mode(mode_name(self.mode_code()))

    def point(self, name: str) -> np.ndarray:
        return point_position(self.tree, q=self.q, point=name, W_p_root=self.W_p_root)

    def link_energies(self):
        return link_energies(self.tree, q=self.q, qd=self.qd, W_p_root=self.W_p_root)

    def _books_here(self):
        got = self._tr.books.get(self.k)
        if got is None:
            raise RosRuntimeError(f'the trace has no energy books at t = {self.t_ns} ns (it keeps them every '
                                  f'{self._tr.book_every} periods): energy_decimation must be the loop\'s '
                                  'book_every')
        return got

    @property
    def books(self):
        return self._books_here()[0]

    @property
    def support_pull(self):
        return self._books_here()[1]

    def contact_forces(self) -> dict:
        """The forces the plant reported after the period that ended at t_k."""
        f = self._tr.rows[self.k - 1, TR_F:TR_F + 6]
        return {'support_normal': f[0], 'support_tangential': f[1], 'free_toe_normal': f[2],
                'free_heel_normal': f[3], 'free_toe_tangential': f[4], 'free_heel_tangential': f[5]}


def book_every(params_file=None) -> int:
    """The plant's ``energy_decimation`` in ``params_file`` (None: the package's params
    file): the periods between the energy books a traced loop must keep for its bag."""
    from vla_biped.ros.params import params_for_node

    from .graph import default_params_file

    path = default_params_file() if params_file is None else params_file
    if not path:
        return DEFAULT_BOOK_EVERY
    return int(params_for_node(path, '/plant').get('energy_decimation', DEFAULT_BOOK_EVERY))


def _final_code(pl) -> int:
    """The mode code (``biped_sim.log.mode_code``) of the plant's current state."""
    from biped_sim.log import mode_code
    return int(mode_code(pl.kernel_buffers().hs.mode, pl.geo.pivot_is_toe))


def _end_reason(res: LoopResult) -> Optional[str]:
    """The plant node's final reason for the last state, or None (interrupted: end_run)."""
    pl = res.plant
    if pl.fallen is not None:
        return 'simulator_failure' if pl.fallen.simulator else 'fall'
    return None if res.interrupted else 'duration'


@dataclass
class LoopBag:
    """What :func:`write_loop_bag` wrote: the bag directory, the messages per topic, and
    where the bag was cut short when the writing was stopped (None: the whole run)."""
    path: Path
    message_counts: Dict[str, int]
    cut_at_ns: Optional[int] = None


def write_loop_bag(res: LoopResult, *, params: ControlParams, bag_path, case=None,
                   duration_s: float, params_file=None, ros_args: Optional[List[str]] = None,
                   progress: Optional[Callable[[int], None]] = None,
                   stop_requested: Optional[Callable[[], bool]] = None) -> LoopBag:
    """Write the bag of the traced closed-loop run ``res`` to ``bag_path`` (replaced if it is
    a previous bag) as the node graph records that run (module doc).  ``params``: the run's
    controller parameters; ``params_file``, ``ros_args``: as ``run_graph`` (the plant's
    decimations, the recorder's chunking ...); ``progress(t_ns)`` every 5000 states;
    ``stop_requested()`` (asked every 1000 states) returning True cuts the bag at the state
    reached (finished and readable, without the run's end: ``LoopBag.cut_at_ns``)."""
    if res.trace is None:
        raise RosRuntimeError('write_loop_bag needs a run of ClosedLoop(trace=True)')
    model = res.plant.model
    bag = _prepare_bag_dir(Path(bag_path))
    ctx = graph_context(params_file, ros_args)
    duration_ns = int(round(duration_s * 1e9))
    rec = None
    try:
        rsp = RobotStatePublisher(context=ctx, parameter_overrides={'robot_description': urdf_string(model)})
        vision = VisionNode(context=ctx, model=model)
        if vision.vision is not None:
            raise RosRuntimeError('write_loop_bag: the vision node is in camera mode; the loop ran ideal vision')
        ctrl = NodeBase('controller', context=ctx)
        cmd_topic = T.topic(T.COMMAND_TOPIC)
        cmd_pub = ctrl.create_publisher(cmd_topic.type, cmd_topic.name, T.writer_qos(cmd_topic))
        plant = PlantNode(context=ctx, model=model,
                          parameter_overrides={'duration_s': duration_ns / 1e9, 'psi_point': params.psi_point})
        if plant.control_steps != 1:
            raise RosRuntimeError(f'write_loop_bag: control_period is {plant.control_steps} sampling periods; '
                                  'the loop\'s controller acts every period')
        if plant.energy_dec != res.trace.book_every:
            raise RosRuntimeError(f'write_loop_bag: energy_decimation is {plant.energy_dec}, the loop kept the '
                                  f'books every {res.trace.book_every} periods')
        rec = RecorderNode(context=ctx, parameter_overrides={'bag_path': str(bag)},
                           custom_data=bag_custom_data(model, params, case=case, duration_s=duration_s))
        view = TracedPlant(res)
        plant.plant = view
        wire = Wire(plant.runtime)
        rows = res.trace.rows
        exchanges = list(res.trace.exchanges)
        final = _end_reason(res)
        spin = ctx.spin_until_idle
        zeros = np.zeros(len(T.JOINT_NAMES))
        cmd = zeros
        side = view.at(0).root.side
        rsp.start()
        cut = None
        for k in range(view.periods + 1):
            if stop_requested is not None and k % 1000 == 0 and k and stop_requested():
                cut = (k - 1) * view.dt_ns
                break
            view.at(k)
            plant._applied = cmd
            plant._side_at_step = side
            plant._publish_state(final if k == view.periods else None)
            if k < view.periods:
                info = plant._info(view.tree)
                cmd = info.sgn * rows[k, TR_TAU:TR_TAU + 18][info.perm]
                side = view.root.side
                cmd_pub.publish(wire.float64_array(cmd, _CMD_DIMS))
                while exchanges and exchanges[0].period_t_ns == view.t_ns:
                    ex = exchanges.pop(0)
                    plant._cmd = cmd
                    plant._on_exchange(_Snapshot(model, ex), ex.t_ns)
            spin()
            if progress is not None and k % 5000 == 0:
                progress(view.t_ns)
        if final is None and cut is None:      # interrupted: what PlantNode.end_run sends
            plant._publish_clock(view.t_ns)
            plant._publish_run_end('interrupted')
            plant._publish_energy()
            spin()
        if exchanges and cut is None:
            raise RosRuntimeError(f'write_loop_bag: {len(exchanges)} exchange(s) outside the traced periods')
    finally:
        if rec is not None:
            rec.close()
        ctx.shutdown()
    return LoopBag(path=bag, message_counts=rec.message_counts, cut_at_ns=cut)


def loop_bag_real_time_factor(model: Model, duration_s: float, *, case: int = 4) -> float:
    """Simulated seconds per wall second of what ``biped walk`` does with its bag: the
    traced compiled loop, then its bag (``vla_biped.nodes.loop_bag``) in a temporary folder."""
    params = control_params(model.config, case=case)
    every = book_every()
    with tempfile.TemporaryDirectory(prefix='vla_biped_bench_') as tmp:
        t0 = time.perf_counter()
        s, res = run_walk(WalkSpec(case=case, duration_s=duration_s), cfg=model.config, trace=True,
                          book_every=every)
        write_loop_bag(res, params=params, bag_path=Path(tmp) / 'bag', case=case, duration_s=duration_s)
        wall = time.perf_counter() - t0
    return s['simulated_time_s'] / wall


__all__ = ['TracedPlant', 'LoopBag', 'write_loop_bag', 'book_every', 'loop_bag_real_time_factor',
           'DEFAULT_BOOK_EVERY']
