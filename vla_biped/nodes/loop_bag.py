"""The bag of a compiled closed-loop run: what ``biped walk`` records, at the loop's speed.

The in-process loop (``biped_control.loop.ClosedLoop``, ``trace=True``) gives exactly the
node graph's run (``vla_biped.nodes.graph.run_graph``: the same states, torques, events and
books, bit for bit), but none of its messages.  :func:`write_loop_bag` writes them
afterwards: it builds the graph's embedded context with the real ``robot_state_publisher``
stand-in, ``vision`` (ideal), ``plant`` and ``recorder`` nodes from the same params file,
and in place of the plant's live :class:`~biped_sim.plant.Plant` hands the plant node a
:class:`TracedPlant` -- the loop's state at t_k, read from its log and trace -- so that the
plant node's own publishing code (``PlantNode.publish_state``, ``publish_exchange_state``) sends the
messages of every state; the controller's command of each period is the loop's torque in
``/joint_states`` order, as the controller node sends it.  The vision node and
robot_state_publisher answer them as in the graph, and the recorder taps them at the same
simulated times.  So the bag has the same topics, types, log times and decoded messages as
the graph's (tested message for message), while the physics ran compiled.

:class:`BagFollower` writes the same bag in a thread while the loop runs (what ``biped
walk`` does).  Ideal vision and a controller acting every sampling period only (``biped
walk``'s runs); the camera's messages come from the vision node running in the graph.

Usage::

    loop = ClosedLoop(model, params, duration_ns=..., trace=True, book_every=book_every())
    res = loop.run()
    bag = write_loop_bag(res, params=params, bag_path=out / 'bag', case=4, duration_s=30.0)

    # or while it runs
    follower = BagFollower(loop, params=params, bag_path=out / 'bag', case=4, duration_s=30.0).start()
    res = loop.run()
    bag = follower.finish(res)
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np

from biped_control.loop import TR_F, TR_QD, TR_TAU, LoopResult, LoopTrace
from biped_control.params import ControlParams, control_params
from biped_control.walk import WalkSpec, run_walk
from biped_sim import kernel as K
from biped_sim.energy import link_energies_packed
from biped_sim import contact as C
from biped_sim.plant import ground_point_k
from biped_sim.model import Model
from biped_sim.log import L_MODE, L_PIVTOE, L_Q, L_ROOT, L_SIDE, mode_name
from biped_sim.tree import Root
from biped_sim.urdf import urdf_string
from vla_biped.ros import RosRuntimeError
from vla_biped.ros.runtime import NodeBase

from . import topics as T
from .controller_node import _CMD_DIMS
from .graph import RobotStatePublisher, _prepare_bag_dir, bag_custom_data, graph_context
from .plant_node import PlantNode, fall_end
from .recorder_node import RecorderNode
from .vision_node import VisionNode
from .wire import Wire, float64_array_cdr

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
    """What the plant node's ``publish_exchange_state`` reads of the plant before a re-rooting."""

    def __init__(self, model, ex):
        self.root, self.tree = ex.root, model.tree(ex.root)
        self.q, self.qd, self.W_p_root = ex.q, ex.qd, ex.W_p_root


class TracedPlant:
    """The loop's plant as it was at the state t_k, read-only, with the attributes the plant
    node publishes from (those of :class:`biped_sim.plant.Plant`): :meth:`at` moves it to
    state ``k`` (0 .. periods; the last is the plant's final state).  Energy books exist at
    the states the trace kept them (``LoopTrace.books``); asking for others is an error."""

    def __init__(self, plant, log: np.ndarray, trace: LoopTrace, periods: Optional[int]):
        pl = self._plant = plant
        self.model = pl.model
        self.dt_ns = pl.dt_ns
        self._log, self._tr = log, trace
        #: the periods of the run (its last state is the plant's final one); None while the
        #: run goes on (a live trace: :meth:`finish` sets it)
        self.periods = periods
        self.events = _Prefix(pl.events)
        self.support_positions = _Prefix(pl.support_positions)
        self.exchange_times_ns = pl.exchange_times_ns
        self.E_Q0 = pl.E_Q0
        #: (log side, log pivot-is-toe) -> (root, tree, packed tree)
        self._roots: Dict[tuple, tuple] = {}
        # footsteps published by state k: the initial one and one per exchange of a period < k
        self._n_ex = 0
        self.k = -1

    @classmethod
    def of(cls, res: LoopResult) -> 'TracedPlant':
        """Over the result of a ``ClosedLoop(trace=True)`` run."""
        if res.trace is None:
            raise RosRuntimeError('write_loop_bag needs a run of ClosedLoop(trace=True)')
        return cls(res.plant, res.log, res.trace, len(res.log))

    def finish(self, periods: int):
        """The run ended after ``periods`` periods: the plant's state is the last one."""
        self.periods = int(periods)

    @property
    def steps(self) -> int:
        return self._plant.steps

    def _root_of(self, key: tuple, root: Optional[Root] = None) -> tuple:
        hit = self._roots.get(key)
        if hit is None:
            if root is None:
                root = Root('right' if key[0] else 'left', 'toe' if key[1] else 'heel')
            tree = self.model.tree(root)
            hit = self._roots[key] = (root, tree, K.pack(tree), K.workspace(tree.n), C.cworkspace(tree.n))
        return hit

    def at(self, k: int) -> 'TracedPlant':
        """State ``k`` (states in increasing order; a live trace: only states whose period
        has ended, or the last one once the run is finished)."""
        if k < self.k:
            self._n_ex = 0
        self.k = k
        self.t_ns = t = k * self.dt_ns
        if self.periods is None or k < self.periods:
            row = self._log[k]
            self.root, self.tree, self.kt, self._ws, self._cw = self._root_of((row[L_SIDE], row[L_PIVTOE]))
            self.q = row[L_Q:L_Q + 18]
            self.W_p_root = row[L_ROOT:L_ROOT + 3]
            self.qd = self._tr.rows[k, TR_QD:TR_QD + 18]
            self._code = int(row[L_MODE])
        else:
            pl = self._plant
            self.root, self.tree, self.kt, self._ws, self._cw = self._root_of(
                (float(pl.root.side == 'right'), float(pl.root.pivot == 'toe')), pl.root)
            self.q, self.qd, self.W_p_root = pl.q, pl.qd, pl.W_p_root
            self._code = None
        self.events.n = int(self._tr.state_events[k])
        ex = self._tr.exchanges
        while self._n_ex < len(ex) and ex[self._n_ex].period_t_ns < t:
            self._n_ex += 1
        self.support_positions.n = 1 + self._n_ex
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
        # Plant.point's own arithmetic (the compiled frames), so that the numbers are the
        # node graph's to the bit
        return self.W_p_root + ground_point_k(self.tree, self.kt, np.ascontiguousarray(self.q), self._ws, self._cw,
                                              name)

    def link_energies(self):
        return link_energies_packed(self.kt, q=self.q, qd=self.qd, W_p_root=self.W_p_root)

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
    end = fall_end(res.plant)
    if end is not None:
        return end
    return None if res.interrupted else 'duration'


@dataclass
class LoopBag:
    """What :func:`write_loop_bag` wrote: the bag directory, the messages per topic, and
    where the bag was cut short when the writing was stopped (None: the whole run)."""
    path: Path
    message_counts: Dict[str, int]
    cut_at_ns: Optional[int] = None


class _Writer:
    """The nodes of the graph but the plant's physics and the controller, over a
    :class:`TracedPlant` (module doc): :meth:`state` publishes what state k brings,
    :meth:`end` what the end of the run does, :meth:`close` finishes the bag."""

    def __init__(self, view: TracedPlant, *, params: ControlParams, bag_path, case, duration_s: float,
                 params_file=None, ros_args: Optional[List[str]] = None):
        model = view.model
        self.view = view
        self.path = Path(bag_path)
        self.ctx = ctx = graph_context(params_file, ros_args)
        self.rec = None
        try:
            self.rsp = RobotStatePublisher(context=ctx,
                                           parameter_overrides={'robot_description': urdf_string(model)})
            vision = VisionNode(context=ctx, model=model)
            if vision.vision is not None:
                raise RosRuntimeError('write_loop_bag: the vision node is in camera mode; the loop ran ideal '
                                      'vision')
            ctrl = NodeBase('controller', context=ctx)
            cmd_topic = T.topic(T.COMMAND_TOPIC)
            self.cmd_pub = ctrl.create_publisher(cmd_topic.type, cmd_topic.name, T.writer_qos(cmd_topic))
            plant = self.plant = PlantNode(context=ctx, model=model, parameter_overrides={
                'duration_s': int(round(duration_s * 1e9)) / 1e9, 'psi_point': params.psi_point})
            if plant.control_steps != 1:
                raise RosRuntimeError(f'write_loop_bag: control_period is {plant.control_steps} sampling '
                                      'periods; the loop\'s controller acts every period')
            if plant.energy_dec != view._tr.book_every:
                raise RosRuntimeError(f'write_loop_bag: energy_decimation is {plant.energy_dec}, the loop kept '
                                      f'the books every {view._tr.book_every} periods')
            # last: a bad parameter of another node leaves a previous bag as it was
            _prepare_bag_dir(self.path)
            self.rec = RecorderNode(context=ctx, parameter_overrides={'bag_path': str(self.path)},
                                    custom_data=bag_custom_data(model, params, case=case, duration_s=duration_s))
        except BaseException:
            self.close()
            raise
        plant.plant = view
        self.wire = Wire(plant.runtime)
        self._cdr = {n: self.rec.bag.cdr_writer(n) for n in ('/joint_states', T.COMMAND_TOPIC)
                     if n in self.rec.topics}
        self.cmd = np.zeros(len(T.JOINT_NAMES))
        self.side = None
        self.n_ex = 0
        self.rsp.start()

    def state(self, k: int, final: Optional[str] = None):
        """The messages of state k (``final``: the plant node's end reason at the last state),
        then, unless it is the last, the command of period k and its exchanges."""
        view, plant = self.view, self.plant
        view.at(k)
        if self.side is None:
            self.side = view.root.side
        # the period that ended at t_k: its command and support side
        plant.held(applied=self.cmd, command=self.cmd, side_at_step=self.side)
        ex = view._tr.exchanges
        more = final is None and (view.periods is None or k < view.periods)
        if more:
            # the command of period k (the loop's torque, in /joint_states order)
            info = plant.tree_info(view.tree)
            cmd = info.sgn * view._tr.rows[k, TR_TAU:TR_TAU + 18][info.perm]
            if (plant.state_only() and not self.rsp.due(view.t_ns)
                    and not (self.n_ex < len(ex) and ex[self.n_ex].period_t_ns == view.t_ns)):
                # most periods: the state and the command are the only messages, and no node
                # of the graph but the recorder acts on them; their CDR goes straight to the
                # bag, the bytes and log time the recorder's tap would write of them
                t = view.t_ns
                self._raw('/joint_states', plant.state_cdr(), t)
                self.cmd, self.side = cmd, view.root.side
                self._raw(T.COMMAND_TOPIC, float64_array_cdr(cmd, _CMD_DIMS), t)
                return
        plant.publish_state(final)
        if more:
            self.cmd, self.side = cmd, view.root.side
            self.cmd_pub.publish(self.wire.float64_array(cmd, _CMD_DIMS))
            while self.n_ex < len(ex) and ex[self.n_ex].period_t_ns == view.t_ns:
                x = ex[self.n_ex]
                self.n_ex += 1
                plant.held(applied=self.cmd, command=cmd, side_at_step=self.side)
                plant.publish_exchange_state(_Snapshot(view.model, x), x.t_ns)
        self.ctx.spin_until_idle()

    def _raw(self, topic: str, cdr: bytes, t_ns: int):
        """A message of the graph written as its CDR at log time ``t_ns`` (if recorded)."""
        write = self._cdr.get(topic)
        if write is not None:
            write(cdr, t_ns)

    def end(self, reason: Optional[str]):
        """After the last state: an interrupted run (``reason`` None) ends as PlantNode.end_run."""
        if reason is None:
            self.plant.publish_end('interrupted')
            self.ctx.spin_until_idle()
        left = len(self.view._tr.exchanges) - self.n_ex
        if left:
            raise RosRuntimeError(f'write_loop_bag: {left} exchange(s) outside the traced periods')

    def close(self) -> Dict[str, int]:
        counts = {}
        if self.rec is not None:
            self.rec.close()
            counts = self.rec.message_counts
        self.ctx.shutdown()
        return counts


def write_loop_bag(res: LoopResult, *, params: ControlParams, bag_path, case=None,
                   duration_s: float, params_file=None, ros_args: Optional[List[str]] = None,
                   progress: Optional[Callable[[int], None]] = None,
                   stop_requested: Optional[Callable[[], bool]] = None) -> LoopBag:
    """Write the bag of the traced closed-loop run ``res`` to ``bag_path`` (replaced if it is
    a previous bag) as the node graph records that run (module doc).  ``params``: the run's
    controller parameters; ``params_file``, ``ros_args``: as ``run_graph`` (the plant's
    decimations, the recorder's chunking ...); ``progress(t_ns)`` every 5000 states;
    ``stop_requested()`` (asked every 1000 states) returning True cuts the bag at the state
    reached (finished and readable, without the run's end: ``LoopBag.cut_at_ns``).
    :class:`BagFollower` writes the same bag while the run goes on."""
    f = BagFollower(None, result=res, params=params, bag_path=bag_path, case=case, duration_s=duration_s,
                    params_file=params_file, ros_args=ros_args, progress=progress,
                    stop_requested=stop_requested)
    return f.finish(res)         # never started: written here


class BagFollower:
    """Write the bag of a traced ``ClosedLoop`` (``trace=True``) in a thread while it runs
    (the loop's compiled chunks release the GIL: the bag costs about what the loop does, and
    the two share the cores).  The same bag as :func:`write_loop_bag` of its result.

    ``start()`` before ``loop.run()``, then ``finish(result)`` (joins; returns the
    :class:`LoopBag`; re-raises what failed in the thread); ``cut()`` makes the thread stop
    at the state it is at (Ctrl-C), the bag finished there, as ``stop_requested()`` (asked every
    1000 states) returning True does.  ``progress(t_ns)``: every 5000 states written.

    While it runs, the interpreter's thread switch interval is ``SWITCH_S`` (restored by
    ``finish``): at Python's default 5 ms the loop's thread waits that long for the GIL
    after each compiled chunk (30 s walk, this machine: 16.8 s with the default, 13.1 s with
    0.2 ms; one after the other 17.2 s)."""

    POLL_S = 0.002
    SWITCH_S = 0.0002

    def __init__(self, loop, *, params: ControlParams, bag_path, case=None, duration_s: float,
                 params_file=None, ros_args: Optional[List[str]] = None,
                 progress: Optional[Callable[[int], None]] = None,
                 stop_requested: Optional[Callable[[], bool]] = None,
                 result: Optional[LoopResult] = None):
        import threading

        # ``result`` instead of ``loop``: a finished run (write_loop_bag), written by finish()
        self.loop = loop
        self.view = (TracedPlant.of(result) if result is not None
                     else TracedPlant(loop.plant, loop.log, loop.live_trace, None))
        self.progress = progress
        self.stop_requested = stop_requested
        self._res: Optional[LoopResult] = None
        self._cut = False
        self._done = threading.Event()
        self._error: Optional[BaseException] = None
        self._bag: Optional[LoopBag] = None
        # the nodes and the bag are made here, so that a bad parameter fails before the run
        self._writer = _Writer(self.view, params=params, bag_path=bag_path, case=case, duration_s=duration_s,
                               params_file=params_file, ros_args=ros_args)
        self._thread = threading.Thread(target=self._run, name='loop-bag', daemon=True)

    def start(self) -> 'BagFollower':
        import sys

        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(self.SWITCH_S)
        self._thread.start()
        return self

    _switch = None

    def cut(self):
        self._cut = True
        self._done.set()

    def finish(self, res: Optional[LoopResult]) -> LoopBag:
        """The run ended with ``res`` (None: it failed; the bag is cut where it is)."""
        if res is None:
            self._cut = True
        else:
            self._res = res
        self._done.set()
        if self._thread.is_alive() or self._thread.ident is not None:
            self._thread.join()
        else:                   # never started: finish the bag here
            self._run()
        if self._switch is not None:
            import sys

            sys.setswitchinterval(self._switch)
            self._switch = None
        if self._error is not None:
            raise self._error
        return self._bag

    def _run(self):
        w, view, loop = self._writer, self.view, self.loop
        dt = view.dt_ns
        k, cut = 0, None
        try:
            stop = self.stop_requested
            while True:
                if self._cut or (stop is not None and k % 1000 == 0 and k and stop()):
                    cut = (k - 1) * dt if k else 0
                    break
                res = self._res
                if res is not None:
                    if view.periods is None:
                        view.finish(len(res.log))
                    if k > view.periods:
                        break
                    w.state(k, _end_reason(res) if k == view.periods else None)
                elif (k + 1) * dt <= loop.ready_ns:
                    w.state(k)
                else:
                    self._done.wait(self.POLL_S)
                    continue
                if self.progress is not None and k % 5000 == 0:
                    self.progress(view.t_ns)
                k += 1
            if cut is None:
                w.end(_end_reason(self._res))
        except BaseException as exc:      # re-raised by finish()
            self._error = exc
        finally:
            try:
                counts = w.close()
            except BaseException as exc:
                self._error = self._error or exc
                counts = {}
            self._bag = LoopBag(path=w.path, message_counts=counts, cut_at_ns=cut)


def walk_with_bag(spec: WalkSpec, *, cfg, bag_path, progress=None, stop_requested=None):
    """``run_walk`` of ``spec`` traced, with a :class:`BagFollower` writing its bag to
    ``bag_path`` from the start of the loop: returns (summary, LoopResult, follower), the
    follower still writing what is left (``follower.finish(res)`` waits for it).  If the run
    fails, the bag is finished as far as it got, and the error is raised."""
    params = control_params(cfg, case=spec.case, kpz=spec.kpz, d=spec.d)
    holder = {}

    def follow(loop):
        holder['f'] = BagFollower(loop, params=params, bag_path=bag_path, case=spec.case,
                                  duration_s=spec.duration_s).start()
    try:
        summary, res = run_walk(spec, cfg=cfg, progress=progress, stop_requested=stop_requested, trace=True,
                                book_every=book_every(), on_loop=follow)
    except BaseException:
        f = holder.get('f')
        if f is not None:
            f.cut()
            try:
                f.finish(None)
            except BaseException:
                pass
        raise
    return summary, res, holder['f']


def loop_bag_real_time_factor(model: Model, duration_s: float, *, case: int = 4) -> float:
    """Simulated seconds per wall second of what ``biped walk`` does with its bag: the
    traced compiled loop with a :class:`BagFollower` writing its bag in a temporary folder."""
    with tempfile.TemporaryDirectory(prefix='vla_biped_bench_') as tmp:
        t0 = time.perf_counter()
        s, res, follower = walk_with_bag(WalkSpec(case=case, duration_s=duration_s), cfg=model.config,
                                         bag_path=Path(tmp) / 'bag')
        follower.finish(res)
        wall = time.perf_counter() - t0
    return s['simulated_time_s'] / wall


__all__ = ['TracedPlant', 'LoopBag', 'write_loop_bag', 'BagFollower', 'walk_with_bag', 'book_every', 'loop_bag_real_time_factor',
           'DEFAULT_BOOK_EVERY']
