"""The closed loop: plant + combined controller, the controller acting every sampling period.

:class:`ClosedLoop` runs the compiled inner loop (:func:`run_chunk`: controller torque,
hybrid step, log) for thousands of steps per call and hands a step back to Python
only when the plant must act (support exchange, repivot, fall), which
:meth:`biped_sim.plant.Plant.finish_step` does exactly as for a single
``Plant.step``.  The head pose is the true one (ideal vision, the paper's assumption), or
with ``vision=VisionSettings(mode='camera', ...)`` the estimate of the simulated head camera
(:mod:`biped_vision.simulated`) used as :mod:`biped_control.head_feedback` describes; the
compiled loop then also stops at every frame capture and release, where Python runs the
estimator, exactly as the ``vision`` and ``controller`` nodes do in the node graph.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numba as nb
import numpy as np
from numba.experimental import structref

from biped_sim import contact as C
from biped_sim.borrow import borrow
from biped_sim.contact import world_frames
from biped_sim.frames import matrix_from_quat, point_world, quat_from_matrix
from biped_sim.kernel import _JIT, Record, _RecordType, _joint_transforms, _record
from biped_sim.log import L_LEN, log_step
from biped_sim.model import Model
from biped_sim.plant import Plant

from .cycle import ExchangeSample
from .compiled import combined_torque_est_k, combined_torque_frames_k, kinematic_head_k, tree_points
from .core import ControllerCore
from .params import ControlParams


class ControlInputs(NamedTuple):
    """The controller's constants through one chunk (a re-rooting or a camera update hands
    the step back before any of them changes)."""
    ctl: np.ndarray             # (4,) psi's reference slide: [t2 [s], W_start (3) [m]] (ControllerCore)
    p: np.ndarray               # (P_LEN,) float64 the packed gains (compiled.pack_params)
    iv: np.ndarray              # (I_LEN,) int64 the packed signs and the reference kind
    W_p_root: np.ndarray        # (3,) [m] world position of the tree's root (the support's ground frame)
    head_body: np.int64         # the body of psi's head point (tree order)
    head_off: np.ndarray        # (3,) [m] the head point in that body's frame
    ref_off: np.ndarray         # (3,) [m] psi's reference point on the support foot, in body 1's frame
    support_right: bool         # the support foot is the right one


class VisionInputs(NamedTuple):
    """How the controller sees the head (ControllerCore.sync_feedback)."""
    vmode: np.int64             # 0 ideal vision (the true head point); 1, 2 the camera estimate
    vW: np.ndarray              # (3,) [m] the dead-reckoned support point (camera)
    vc: np.ndarray              # (3,) [m] the head point or its correction (camera)
    qc: np.ndarray              # (n,) scratch: the controller's coordinates (camera)


class ControlFrames(Record):
    """The controller's scratch (ControllerCore): its kinematics workspace and the world
    frames of its coordinates (camera vision), one row.  Its own, so that the plant's frames
    (``biped_sim.contact.frames_at``) are only ever written by the plant.  A kernel record
    (it holds one: see :class:`biped_sim.kernel.Record`)."""
    ws: object                  # the controller's kernel workspace (joint transforms)
    WR: np.ndarray              # (n, 3, 3) body rotations in the world frame
    Wp: np.ndarray              # (n, 3) [m] body origins relative to the root
    row: np.ndarray             # (n,) scratch row


@structref.register
class _ControlFramesType(_RecordType):
    pass


_record(ControlFrames, _ControlFramesType, "ws WR Wp row")


@nb.njit(cache=True)
def _new_control_frames(*args):
    return ControlFrames(*args)


ControlFrames._new = _new_control_frames


class ChunkOutputs(NamedTuple):
    """What a chunk leaves: its events, its log rows, their trace rows and the last
    period's torque."""
    ev_all: np.ndarray          # (cap, 3) int64 rows (t_ns, kind ``C.EV_*``, arg) of the chunk's events
    ev_all_n: np.ndarray        # (1,) int64 their count (the caller resets it)
    log: np.ndarray             # (cap, L_LEN) the log rows (biped_sim.log)
    log_n: np.ndarray           # (1,) int64 rows written
    tau: np.ndarray             # (n,) [N m] the torque of the last period (to finish a stopped step)
    tr: np.ndarray              # (cap, TR_LEN) the trace row of each log row (no rows: no trace)


# The trace of a period (``ClosedLoop(trace=True)``), one row beside each log row: what the
# plant node publishes of that period beyond the log -- the rates at its start, the torque
# over it, the contact forces of its start as the plant reports them after it
# (``Plant.contact_forces``), and how many kernel events the chunk had met by its end.
TR_QD = 0                   # qd (18) at the start of the period
TR_TAU = 18                 # tau (18) [N m] over the period, tree order
TR_F = 36                   # support normal, tangential; free toe, heel normal; toe, heel tangential [N]
TR_EV = 42                  # kernel event rows of the chunk after the period (a count)
TR_LEN = 43
TR_FORCES = (C.F_NSUP, C.F_FSUP, C.F_LN, C.F_LN + 1, C.F_LT, C.F_LT + 1)
TR_FORCES_A = np.array(TR_FORCES, dtype=np.int64)


@nb.njit(**_JIT)
def run_chunk(kt, geo, hs, sc, ci, vi, fr, out, t0_ns, dt_ns, n_steps):
    """Up to ``n_steps`` closed-loop steps of the hybrid state ``hs`` (``C.HybridState``,
    with the scratch ``sc``, ``C.Scratch``) from ``t0_ns``, under the controller's
    :class:`ControlInputs` ``ci``, :class:`VisionInputs` ``vi`` (``vmode`` 0: ideal vision;
    1, 2: the camera estimate as ``combined_torque_est_k`` takes it) and
    :class:`ControlFrames` ``fr``, into :class:`ChunkOutputs` ``out``.

    Returns (code, k, used): k complete steps done; if code != R_DONE, step k was
    stopped by the plant after ``used`` seconds and must be finished by the caller with
    the torque left in ``out.tau``.

    The steps run on borrowed views of the arguments (:mod:`biped_sim.borrow`: the same
    arrays, no reference counting), which live only inside this call.
    """
    return _run_chunk(borrow(kt), borrow(geo), borrow(hs), borrow(sc), borrow(ci), borrow(vi), borrow(fr),
                      borrow(out), t0_ns, dt_ns, n_steps)


@nb.njit(**_JIT)
def _run_chunk(kt, geo, hs, sc, ci, vi, fr, out, t0_ns, dt_ns, n_steps):
    q, qd, mode = hs.q, hs.qd, hs.mode
    ws, ev, evn = sc.ws, sc.ev, sc.evn
    ctl, p, iv, W_p_root, ref_off = ci.ctl, ci.p, ci.iv, ci.W_p_root, ci.ref_off
    head_body, head_off, support_right = ci.head_body, ci.head_off, ci.support_right
    vmode, vW, vc, qc = vi.vmode, vi.vW, vi.vc, vi.qc
    WR, Wp, row = fr.WR, fr.Wp, fr.row
    ev_all, ev_all_n, log, log_n, tau, tr = out.ev_all, out.ev_all_n, out.log, out.log_n, out.tau, out.tr
    forces = sc.forces_out
    n = q.shape[0]
    dt = dt_ns * 1e-9
    W_start = ctl[1:4]
    cw = sc.cw
    head_kin = np.empty(3)
    head = np.empty(3)
    for k in range(n_steps):
        t_ns = t0_ns + k * dt_ns
        t = t_ns * 1e-9
        free_floating = mode[C.M_CT] == 0 and mode[C.M_CH] == 0
        if vmode == 0:
            # the state's frames, as the last step left them (computed here at a chunk's
            # start), serve the controller, the log and the step's first stage alike
            C.frames_at(kt, q, ws, cw)
            combined_torque_frames_k(kt, q, W_p_root, t, ctl[0], W_start, support_right, free_floating, p, iv,
                                     head_body, head_off, ref_off, cw.WR, cw.Wp, row, tau, head)
        else:
            for j in range(n):
                qc[j] = q[j]
            qc[0] = 0.0
            # the controller's frames are of its own coordinates, in its own workspace
            combined_torque_est_k(kt, qc, vW, vmode, vc, t, ctl[0], W_start, support_right, free_floating, p,
                                  iv, head_body, head_off, ref_off, fr.ws, WR, Wp, row, tau, head_kin)
            # the log is of the true state
            C.frames_at(kt, q, ws, cw)
        # log the state at the start of the period
        lrow = log_n[0]
        log_step(kt, geo, q, qd, tau, mode, W_p_root, head_body, head_off, support_right, t_ns, cw.WR, cw.Wp, log,
                 log_n)
        traced = lrow < tr.shape[0]
        if traced:
            for j in range(n):
                tr[lrow, TR_QD + j] = qd[j]
                tr[lrow, TR_TAU + j] = tau[j]
        evn[0] = 0
        code, used = C.advance(kt, geo, hs, tau, dt, sc)
        for e in range(evn[0]):
            m = ev_all_n[0]
            if m < ev_all.shape[0]:
                ev_all[m, 0] = t_ns + round(ev[e, 2] * 1e9)
                ev_all[m, 1] = ev[e, 0]
                ev_all[m, 2] = ev[e, 1]
                ev_all_n[0] = m + 1
        if code != C.R_DONE:
            return code, k, used
        if traced:
            for j in range(6):
                tr[lrow, TR_F + j] = forces[TR_FORCES_A[j]]
            tr[lrow, TR_EV] = ev_all_n[0]
        if ev_all_n[0] > ev_all.shape[0] - C.EVBUF:
            return C.R_DONE, k + 1, 0.0
    return C.R_DONE, n_steps, 0.0


@dataclass
class LoopResult:
    """What a closed-loop run leaves: the plant (final state, events, books), the log
    (rows of LOG_NAMES), whether it was interrupted, and the state at each support exchange
    before re-rooting (what the plant node publishes on /gait/exchange_state: the
    walking cycle's Poincare section, :mod:`biped_control.cycle`)."""
    plant: Plant
    log: np.ndarray
    interrupted: bool = False
    vision: dict | None = None
    exchanges: list = field(default_factory=list)
    trace: "LoopTrace | None" = None


@dataclass
class TracedExchange:
    """A support exchange as the plant node publishes it (/gait/exchange_state): the old
    tree's root, its state before re-rooting, the torque of the period (tree order) and
    the start of that period [ns]."""
    t_ns: int
    period_t_ns: int
    root: object
    q: np.ndarray
    qd: np.ndarray
    W_p_root: np.ndarray
    tau: np.ndarray


@dataclass
class LoopTrace:
    """What ``ClosedLoop(trace=True)`` keeps beyond the log, so that the messages the plant
    and controller nodes would have published can be written afterwards
    (``vla_biped.nodes.loop_bag``): ``rows`` (periods, TR_LEN) beside the log rows (TR_*
    columns); ``state_events[k]``: how many of ``plant.events`` the plant had met when it
    reached the state t_k (k = 0 .. periods; the last is every event); ``books[k]``:
    (EnergyBooks, SupportPull) at every ``book_every``-th state and at the last;
    ``exchanges``: :class:`TracedExchange` records."""
    rows: np.ndarray
    state_events: np.ndarray
    books: dict
    exchanges: list
    book_every: int


class ClosedLoop:
    """Plant + combined controller for one case or explicit gains; ``vision``: a
    :class:`biped_vision.simulated.VisionSettings` (default: ideal)."""

    CHUNK = 5000

    def __init__(self, model: Model, params: ControlParams, *, duration_ns: int, log_capacity: int | None = None,
                 vision=None, trace: bool = False, book_every: int = 500):
        self.model = model
        self.params = params
        self.plant = Plant(model)
        self.plant.on_exchange = self._on_exchange
        self.exchanges: list[ExchangeSample] = []
        self.duration_ns = int(duration_ns)
        dt = self.plant.dt_ns
        cap = log_capacity if log_capacity is not None else self.duration_ns // dt + 2
        self.log = np.zeros((cap, L_LEN))
        # trace=True: what the node graph would publish beyond the log (LoopTrace)
        self.tracing = bool(trace)
        if self.tracing and (vision is not None and vision.camera):
            raise ValueError("ClosedLoop: trace=True is for ideal vision (the camera's messages come from the "
                             "vision node: run the node graph)")
        if self.tracing and book_every < 1:
            raise ValueError(f"ClosedLoop: book_every must be >= 1, got {book_every!r}")
        self.book_every = int(book_every)
        self._tr = np.zeros((cap if self.tracing else 0, TR_LEN))
        self._state_events = np.zeros(cap + 1 if self.tracing else 0, dtype=np.int64)
        self._books: dict = {}
        self._tr_exchanges: list[TracedExchange] = []
        #: the run's time up to which the log, the trace and the plant's lists are complete
        #: (set after every chunk's bookkeeping): a reader in another thread (a bag writer
        #: following the run) may use every period that ends at or before it
        self.ready_ns = 0
        self._log_n = np.zeros(1, dtype=np.int64)
        self._ev_all = np.zeros((4096, 3), dtype=np.int64)
        self._ev_all_n = np.zeros(1, dtype=np.int64)
        self.vision = None          # biped_vision.simulated.SimulatedVision (camera mode)
        pl = self.plant
        feedback = None
        if vision is not None and vision.camera:
            from biped_vision.simulated import SimulatedVision

            self.vision = SimulatedVision(vision, dt_ns=dt)
            feedback = ControllerCore.initial_feedback(policy=vision.policy, q=pl.q, W_p_root=pl.W_p_root)
            self._next_vision = 0
        self.core = ControllerCore(params, n=pl.tree.n, feedback=feedback)
        core = self.core
        # made once: a record costs about 0.2 ms to make (its compiled constructor is typed
        # in Python), and the core's arrays are never replaced
        self._fr = ControlFrames(ws=core.ws, WR=core.WR, Wp=core.Wp, row=core.row)
        self._root = pl.root
        self._refresh_tree()
        self.core.start(pl.kt, pl.q, pl.W_p_root, ref_off=self.ref_off)
        if self.tracing:
            self._books[0] = (pl.books, pl.support_pull)

    @property
    def feedback(self):
        """The camera feedback (:class:`~biped_control.head_feedback.HeadFeedback`), or None."""
        return self.core.feedback

    def _refresh_tree(self):
        pl = self.plant
        self.head_body, self.head_off, self.ref_off = tree_points(pl.tree, self.params)

    def load_exchange_kernels(self) -> None:
        """Load (or compile) the kernels a run first meets at its first support exchange
        (psi's sliding reference), so that a warm-up period before a timed run
        (:func:`biped_control.walk.run_walk`) leaves none to load inside it: the first
        exchange of a process spent 10-12 ms loading them.  It overwrites the controller's
        scratch frames, so it is for a warm-up loop that is not run on."""
        pl = self.plant
        self.core.reference_now(pl.kt, pl.q, pl.W_p_root, t_ns=pl.t_ns, ref_off=self.ref_off)

    def _on_exchange(self, plant: Plant, t_ns: int):
        self.exchanges.append(ExchangeSample(t_ns=int(t_ns), side=plant.root.side, q=plant.q.copy(),
                                             qd=plant.qd.copy()))
        if self.tracing:
            self._tr_exchanges.append(TracedExchange(
                t_ns=int(t_ns), period_t_ns=int(plant.t_ns), root=plant.root, q=plant.q.copy(),
                qd=plant.qd.copy(), W_p_root=plant.W_p_root.copy(), tau=self.core.tau.copy()))
        self.core.on_exchange(plant.kt, plant.q, plant.W_p_root, t_ns=plant.t_ns, t_exchange_ns=t_ns,
                              ref_off=self.ref_off)

    @property
    def live_trace(self) -> LoopTrace:
        """The trace as it is being written (trace=True): the loop's own arrays, complete for
        the periods up to :attr:`ready_ns`; :meth:`run`'s result holds the trimmed copy."""
        if not self.tracing:
            raise ValueError("ClosedLoop: live_trace needs trace=True")
        return LoopTrace(rows=self._tr, state_events=self._state_events, books=self._books,
                         exchanges=self._tr_exchanges, book_every=self.book_every)

    def _trace_period_end(self, row: int):
        """The trace of period ``row``, ended in Python (a handed-back or single step): the
        forces the plant reports after it and every event met by then."""
        pl = self.plant
        f = pl.contact_forces()
        self._tr[row, TR_F:TR_F + 6] = (f["support_normal"], f["support_tangential"], f["free_toe_normal"],
                                       f["free_heel_normal"], f["free_toe_tangential"], f["free_heel_tangential"])
        self._state_events[row + 1] = len(pl.events)

    def _trace_books(self):
        pl = self.plant
        k = pl.t_ns // pl.dt_ns
        if k % self.book_every == 0:
            self._books[k] = (pl.books, pl.support_pull)

    def _after_step(self):
        pl = self.plant
        if pl.root != self._root:
            self.core.on_support_change(tree=pl.tree, kt=pl.kt, q=pl.q, old_root=self._root)
            self._root = pl.root

    def _true_frames(self):
        """World frames of the true state into the core's WR, Wp (the log is of the true state)."""
        pl, core = self.plant, self.core
        _joint_transforms(pl.kt, pl.q, core.ws.R, core.ws.ph)
        world_frames(pl.kt, core.ws, core.WR, core.Wp)

    def _vision_now(self):
        """Camera mode, at a capture or release instant (start of the period): the kinematic
        head point for predict, and the camera's update with the true head pose (as the plant
        node publishes it on /head_pose/ground_truth).  Returns the released estimate."""
        pl, core = self.plant, self.core
        t = pl.t_ns
        hb = int(self.head_body)
        if self.vision.is_capture(t):
            q, W = core.coordinates(pl.q, pl.W_p_root)
            K = np.zeros(3)
            kinematic_head_k(pl.kt, q, W, np.int64(hb), self.head_off, core.ws, core.WR, core.Wp, K)
            self.feedback.record_kinematic_head(t, K)
        self._true_frames()
        head = point_world(core.WR, core.Wp, hb, self.head_off, pl.W_p_root)
        R = matrix_from_quat(quat_from_matrix(core.WR[hb]))
        est = self.vision.update(t_ns=t, W_R_H=R, W_p_H=np.array(head))
        self._next_vision = self.vision.next_call_ns(t)
        return est

    def run(self, *, progress=None, stop_requested=None, wall_budget_s: float | None = None) -> LoopResult:
        """Run to the duration or a fall.  ``progress(t_ns)`` is called every chunk;
        ``stop_requested()`` returning True ends the run early (interrupted).  After every
        chunk the energy books are checked (a run whose books stop closing ends as a
        simulator failure), and a run over ``wall_budget_s`` seconds of wall-clock time
        ends as one too (so that no single run can hang a search); the budget counts from
        the end of the first chunk, which on a cold cache compiles the kernels (minutes: not
        the run's own time)."""

        pl = self.plant
        interrupted = False
        t_wall0 = time.perf_counter()
        first_chunk = True
        while pl.fallen is None and pl.t_ns < self.duration_ns:
            if wall_budget_s is not None and time.perf_counter() - t_wall0 > wall_budget_s:
                pl.simulator_failure(pl.t_ns, f"wall-clock budget of {wall_budget_s:g} s exceeded at "
                                              f"t = {pl.t_ns * 1e-9:.3f} s simulated")
                break
            if stop_requested is not None and stop_requested():
                interrupted = True
                break
            # chunks end at whole seconds, where the energy books are checked
            to_check = (pl.BOOK_CHECK_NS - pl.t_ns % pl.BOOK_CHECK_NS) // pl.dt_ns
            n = min(self.CHUNK, to_check, (self.duration_ns - pl.t_ns) // pl.dt_ns)
            if self.tracing:
                # chunks end at the states whose energy books the trace keeps
                n = min(n, self.book_every - (pl.t_ns // pl.dt_ns) % self.book_every)
            if n <= 0:
                break
            est = None
            if self.vision is not None:
                if pl.t_ns >= self._next_vision:
                    # the estimate released now is used from the next period on, as in the
                    # node graph (the vision node answers the state of this period)
                    est = self._vision_now()
                    n = 1
                else:
                    n = min(n, (self._next_vision - pl.t_ns) // pl.dt_ns)
            if pl.pending_exchange:
                # a deferred exchange (min_step_time) is checked by Plant.finish_step at the
                # end of every step: step one period at a time through it, like Plant.step
                core = self.core
                tau = core.torque(pl.kt, pl.q, pl.W_p_root, t_ns=pl.t_ns, support_right=pl.root.side == "right",
                                  free_floating=pl.free_floating, head_body=self.head_body, head_off=self.head_off,
                                  ref_off=self.ref_off, record_head=False).copy()
                if self.vision is not None:
                    self._true_frames()
                row = int(self._log_n[0])
                log_step(pl.kt, pl.geo, pl.q, pl.qd, tau, pl.kernel_buffers().hs.mode, pl.W_p_root,
                         np.int64(self.head_body), self.head_off, pl.root.side == "right", np.int64(pl.t_ns), core.WR,
                         core.Wp, self.log, self._log_n)
                if self.tracing:
                    self._tr[row, TR_QD:TR_QD + pl.tree.n] = pl.qd
                    self._tr[row, TR_TAU:TR_TAU + pl.tree.n] = tau
                pl.step(tau=tau)
                if self.tracing:
                    self._trace_period_end(row)
                self._refresh_tree()
            else:
                core = self.core
                hs, sc = pl.kernel_buffers()
                ci = ControlInputs(ctl=core.ctl, p=core.p, iv=core.iv, W_p_root=pl.W_p_root,
                                   head_body=np.int64(self.head_body), head_off=self.head_off, ref_off=self.ref_off,
                                   support_right=pl.root.side == "right")
                vi = VisionInputs(vmode=core.vmode, vW=core.vW, vc=core.vc, qc=core.qc)
                fr = self._fr
                out = ChunkOutputs(ev_all=self._ev_all, ev_all_n=self._ev_all_n, log=self.log, log_n=self._log_n,
                                   tau=core.tau, tr=self._tr)
                row0, base = int(self._log_n[0]), len(pl.events)
                code, k, used = run_chunk(pl.kt, pl.geo, hs, sc, ci, vi, fr, out, np.int64(pl.t_ns),
                                          np.int64(pl.dt_ns), np.int64(n))
                pl.absorb_steps(n_steps=int(k), events=self._ev_all[: int(self._ev_all_n[0])], code=int(code),
                                used=float(used), tau=core.tau.copy())
                self._ev_all_n[0] = 0
                if self.tracing:
                    k = int(k)
                    self._state_events[row0 + 1:row0 + k + 1] = base + self._tr[row0:row0 + k, TR_EV].astype(np.int64)
                    if code != C.R_DONE:
                        self._trace_period_end(row0 + k)
                if code != C.R_DONE:
                    self._refresh_tree()
            self._after_step()
            pl.check_books_if_due()
            if self.tracing:
                self._trace_books()
            if est is not None and not est.lost:
                self.feedback.on_estimate(est.t_ns, est.W_p_H)
                self.core.sync_feedback()
            self.ready_ns = pl.t_ns
            if progress is not None:
                progress(pl.t_ns)
            if first_chunk:
                first_chunk, t_wall0 = False, time.perf_counter()
        if self.vision is not None and not interrupted and pl.t_ns >= self._next_vision:
            # the camera also sees the final state (as the vision node does): statistics only
            self._vision_now()
        trace = None
        if self.tracing:
            periods = int(self._log_n[0])
            self._state_events[periods] = len(pl.events)      # the last state: every event
            self._books[pl.t_ns // pl.dt_ns] = (pl.books, pl.support_pull)
            self.ready_ns = pl.t_ns
            # views, not copies: rows once written are never written again (a copy of a 30 s
            # log is 40 MB, 47 ms: 2% of the walk)
            trace = LoopTrace(rows=self._tr[:periods], state_events=self._state_events[:periods + 1],
                              books=dict(self._books), exchanges=list(self._tr_exchanges),
                              book_every=self.book_every)
        return LoopResult(plant=pl, log=self.log[: int(self._log_n[0])], interrupted=interrupted,
                          vision=self.vision.stats() if self.vision is not None else None,
                          exchanges=list(self.exchanges), trace=trace)
