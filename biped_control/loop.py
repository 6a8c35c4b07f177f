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
from dataclasses import dataclass

import numba as nb
import numpy as np

from biped_sim import contact as C
from biped_sim.kernel import _JIT
from biped_sim.model import Model
from biped_sim.plant import Plant

from biped_sim.contact import world_frames
from biped_sim.kernel import _joint_transforms

from .compiled import (I_REF, P_OFF, combined_torque_est_k, combined_torque_k, kinematic_head_k, pack_params,
                       reference_k, root_change_shift, support_reference_k, tree_points)
from .head_feedback import HeadFeedback
from .params import ControlParams

# log columns (one row per sampling period, at the start of the period)
(L_T, L_Q8, L_QD8, L_HEADZ, L_WAISTZ, L_PIN, L_PABS, L_PPOS, L_MODE, L_SIDE, L_PELVY, L_HEADY, L_PIVTOE,
 L_ROOT) = range(14)
L_Q = L_ROOT + 3          # the tree coordinates q[0..17] (for stick figures and replay)
L_LEN = L_Q + 18
LOG_NAMES = ("t", "q8", "q8_dot", "head_z", "waist_z", "power", "power_abs", "power_pos", "mode", "support_right",
             "pelvis_y", "head_y", "pivot_toe", "root_x", "root_y", "root_z") + tuple(f"q{i}" for i in range(18))
SUPPORT_CONTACT = ("flat", "toe", "heel")
FREE_CONTACT = ("air", "toe", "heel", "flat")


@nb.njit(**_JIT)
def mode_code(mode, pivot_is_toe):
    sc = 0 if mode[C.M_Q1] == 0 else (1 if pivot_is_toe else 2)
    ss = mode[C.M_Y1]
    ct, ch = mode[C.M_CT], mode[C.M_CH]
    fc = 3 if (ct == 1 and ch == 1) else (1 if ct == 1 else (2 if ch == 1 else 0))
    fsl = 1 if (fc > 0 and mode[C.M_FT] == C.SLIP) else 0
    return sc + 3 * ss + 6 * fc + 24 * fsl


def mode_name(code: int) -> str:
    code = int(code)
    sc, ss, fc, fsl = code % 3, (code // 3) % 2, (code // 6) % 4, code // 24
    sup = f"{SUPPORT_CONTACT[sc]}-{'slip' if ss else 'stick'}"
    free = "air" if fc == 0 else f"{FREE_CONTACT[fc]}-{'slip' if fsl else 'stick'}"
    return f"{sup}/{free}"


@nb.njit(**_JIT)
def run_chunk(kt, geo, q, qd, mode, fs, W_p_root, ctl, p, iv, head_body, head_off, ref_off, support_right,
              t0_ns, dt_ns, n_steps, ws, cw, fb, books, ev, evn, forces, ev_all, ev_all_n, log, log_n, tau,
              WR, Wp, row, vmode, vW, vc, qc):
    """Up to ``n_steps`` closed-loop steps from ``t0_ns``.  ``ctl`` = [t2 [s], W_start (3)].
    ``vmode`` 0: ideal vision (the true head point); 1, 2: the camera estimate as
    ``combined_torque_est_k`` takes it (``vW`` the dead-reckoned support point, ``vc`` the
    head point or correction, ``qc`` (n,) scratch for the controller's coordinates).

    Returns (code, k, used): k complete steps done; if code != R_DONE, step k was
    stopped by the plant after ``used`` seconds and must be finished by the caller with
    the torque left in ``tau``.
    """
    n = q.shape[0]
    dt = dt_ns * 1e-9
    W_start = ctl[1:4]
    head_kin = np.empty(3)
    for k in range(n_steps):
        t_ns = t0_ns + k * dt_ns
        t = t_ns * 1e-9
        free_floating = mode[C.M_CT] == 0 and mode[C.M_CH] == 0
        if vmode == 0:
            combined_torque_k(kt, q, W_p_root, t, ctl[0], W_start, support_right, free_floating, p, iv,
                              head_body, head_off, ref_off, ws, WR, Wp, row, tau)
        else:
            for j in range(n):
                qc[j] = q[j]
            qc[0] = 0.0
            combined_torque_est_k(kt, qc, vW, vmode, vc, t, ctl[0], W_start, support_right, free_floating, p,
                                  iv, head_body, head_off, ref_off, ws, WR, Wp, row, tau, head_kin)
            # the log is of the true state
            _joint_transforms(kt, q, ws.R, ws.ph)
            world_frames(kt, ws, WR, Wp)
        # log the state at the start of the period (frames are current from the controller)
        log_step(kt, geo, q, qd, tau, mode, W_p_root, head_body, head_off, support_right, t_ns, WR, Wp, log, log_n)
        evn[0] = 0
        code, used = C.advance(kt, geo, q, qd, tau, mode, fs, dt, ws, cw, fb, books, ev, evn, forces)
        for e in range(evn[0]):
            m = ev_all_n[0]
            if m < ev_all.shape[0]:
                ev_all[m, 0] = t_ns + round(ev[e, 2] * 1e9)
                ev_all[m, 1] = ev[e, 0]
                ev_all[m, 2] = ev[e, 1]
                ev_all_n[0] = m + 1
        if code != C.R_DONE:
            return code, k, used
        if ev_all_n[0] > ev_all.shape[0] - C.EVBUF:
            return C.R_DONE, k + 1, 0.0
    return C.R_DONE, n_steps, 0.0


@nb.njit(**_JIT)
def _pt(WR, Wp, b, off, out):
    C.point_world(WR, Wp, b, off, out)


@nb.njit(**_JIT)
def log_step(kt, geo, q, qd, tau, mode, W_p_root, head_body, head_off, support_right, t_ns, WR, Wp, log, log_n):
    """Append one log row (LOG_NAMES) for the state at the start of a period under ``tau``.
    WR, Wp must hold the world frames of ``q`` (as after the controller)."""
    n = q.shape[0]
    i = log_n[0]
    if i >= log.shape[0]:
        return
    P = np.empty(3)
    pin = 0.0
    pabs = 0.0
    ppos = 0.0
    for j in range(n):
        pw = tau[j] * qd[j]
        pin += pw
        pabs += abs(pw)
        if pw > 0.0:
            ppos += pw
    log[i, L_T] = t_ns
    log[i, L_Q8] = q[8]
    log[i, L_QD8] = qd[8]
    _pt(WR, Wp, head_body, head_off, P)
    log[i, L_HEADZ] = P[2] + W_p_root[2]
    log[i, L_HEADY] = P[1] + W_p_root[1]
    # waist height: the pelvis centre of mass (body 4)
    _pt(WR, Wp, 4, kt.com[4], P)
    log[i, L_WAISTZ] = P[2] + W_p_root[2]
    log[i, L_PELVY] = P[1] + W_p_root[1]
    log[i, L_PIN] = pin
    log[i, L_PABS] = pabs
    log[i, L_PPOS] = ppos
    log[i, L_MODE] = mode_code(mode, geo.pivot_is_toe)
    log[i, L_SIDE] = 1.0 if support_right else 0.0
    log[i, L_PIVTOE] = 1.0 if geo.pivot_is_toe else 0.0
    for r in range(3):
        log[i, L_ROOT + r] = W_p_root[r]
    for j in range(n):
        log[i, L_Q + j] = q[j]
    log_n[0] = i + 1


@dataclass
class LoopResult:
    """What a closed-loop run leaves: the plant (final state, events, books), the log
    (rows of LOG_NAMES), whether it was interrupted."""
    plant: Plant
    log: np.ndarray
    interrupted: bool = False
    vision: dict | None = None


class ClosedLoop:
    """Plant + combined controller for one case or explicit gains; ``vision``: a
    :class:`biped_vision.simulated.VisionSettings` (default: ideal)."""

    CHUNK = 5000

    def __init__(self, model: Model, params: ControlParams, *, duration_ns: int, log_capacity: int | None = None,
                 vision=None):
        self.model = model
        self.params = params
        self.plant = Plant(model)
        self.plant.on_exchange = self._on_exchange
        self.duration_ns = int(duration_ns)
        dt = self.plant.dt_ns
        cap = log_capacity if log_capacity is not None else self.duration_ns // dt + 2
        self.log = np.zeros((cap, L_LEN))
        self._log_n = np.zeros(1, dtype=np.int64)
        self.p, self.iv = pack_params(params)
        self.ctl = np.zeros(4)
        self._ev_all = np.zeros((4096, 3), dtype=np.int64)
        self._ev_all_n = np.zeros(1, dtype=np.int64)
        self._tau = np.zeros(18)
        self._WR = np.zeros((18, 3, 3))
        self._Wp = np.zeros((18, 3))
        self._row = np.zeros(18)
        self._qc = np.zeros(18)
        self._vW = np.zeros(3)
        self._vc = np.zeros(3)
        self._vmode = np.int64(0)
        self.vision = None          # biped_vision.simulated.SimulatedVision (camera mode)
        self.feedback = None        # HeadFeedback (camera mode)
        if vision is not None and vision.camera:
            from biped_vision.simulated import SimulatedVision

            pl = self.plant
            self.vision = SimulatedVision(vision, dt_ns=dt)
            self.feedback = HeadFeedback(policy=vision.policy,
                                         W_support0=pl.W_p_root + np.array([0.0, pl.q[0], 0.0]))
            self._next_vision = 0
            self._sync_feedback()
        self._root = self.plant.root
        self._refresh_tree()
        # the first reference: the support foot's point at t = 0 (t2 = 0), no slide
        self.ctl[0] = 0.0
        self.ctl[1:4] = self._reference_now(sliding=False)

    def _refresh_tree(self):
        pl = self.plant
        self.head_body, self.head_off, self.ref_off = tree_points(pl.tree, self.params)

    def _controller_state(self):
        """(q, W_p_root) as the controller sees them: the true state, or in camera mode the
        coordinates without the slip and the dead-reckoned support point."""
        pl = self.plant
        if self.feedback is None:
            return pl.q, pl.W_p_root
        self._qc[:] = pl.q
        self._qc[0] = 0.0
        return self._qc, self.feedback.W_est

    def _sync_feedback(self):
        fb = self.feedback
        self._vW[:] = fb.W_est
        self._vc[:] = fb.vc
        self._vmode = np.int64(fb.vmode)

    def _reference_now(self, *, sliding: bool = True) -> np.ndarray:
        """psi's reference now: the sliding one, or the support foot's own point."""
        pl = self.plant
        q, W = self._controller_state()
        _joint_transforms(pl.kt, q, pl.ws.R, pl.ws.ph)
        world_frames(pl.kt, pl.ws, self._WR, self._Wp)
        out = np.zeros(3)
        if sliding:
            reference_k(q, W, pl.t_ns * 1e-9, self.ctl[0], self.ctl[1:4].copy(), self.p, self.iv,
                        self.ref_off, self._WR, self._Wp, out)
        else:
            support_reference_k(q, W, self.iv[I_REF], self.ref_off, self.p[P_OFF], self._WR,
                                self._Wp, out)
        return out

    def _on_exchange(self, plant: Plant, t_ns: int):
        # psi's reference slides from where it is now (on the old support) to the new support
        self.ctl[1:4] = self._reference_now()
        self.ctl[0] = t_ns * 1e-9

    def _after_step(self):
        """Camera mode: a change of support point moves the dead-reckoned one (encoders)."""
        pl = self.plant
        if pl.root != self._root:
            if self.feedback is not None:
                q, _ = self._controller_state()
                self.feedback.on_support_change(root_change_shift(tree=pl.tree, kt=pl.kt, q=q, old_root=self._root,
                                                                  ws=pl.ws, WR=self._WR, Wp=self._Wp))
                self._sync_feedback()
            self._root = pl.root

    def _vision_now(self):
        """Camera mode, at a capture or release instant (start of the period): the kinematic
        head point for predict, and the camera's update with the true head pose (as the plant
        node publishes it on /head_pose/ground_truth).  Returns the released estimate."""
        from biped_sim.nodes.plant_node import point_world as point_world_py
        from biped_sim.nodes.wire import matrix_from_quat, quat_from_matrix

        pl = self.plant
        t = pl.t_ns
        hb = int(self.head_body)
        if self.vision.is_capture(t):
            q, W = self._controller_state()
            K = np.zeros(3)
            kinematic_head_k(pl.kt, q, W, np.int64(hb), self.head_off, pl.ws, self._WR, self._Wp, K)
            self.feedback.record_kinematic_head(t, K)
        _joint_transforms(pl.kt, pl.q, pl.ws.R, pl.ws.ph)
        world_frames(pl.kt, pl.ws, self._WR, self._Wp)
        head = point_world_py(self._WR, self._Wp, hb, self.head_off, pl.W_p_root)
        R = matrix_from_quat(quat_from_matrix(self._WR[hb]))
        est = self.vision.update(t_ns=t, W_R_H=R, W_p_H=np.array(head))
        self._next_vision = self.vision.next_call_ns(t)
        return est

    def run(self, *, progress=None, stop_requested=None, wall_budget_s: float | None = None) -> LoopResult:
        """Run to the duration or a fall.  ``progress(t_ns)`` is called every chunk;
        ``stop_requested()`` returning True ends the run early (interrupted).  After every
        chunk the energy books are checked (a run whose books stop closing ends as a
        simulator failure), and a run over ``wall_budget_s`` seconds of wall-clock time
        ends as one too (so that no single run can hang a search)."""

        pl = self.plant
        interrupted = False
        t_wall0 = time.perf_counter()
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
                tau = np.zeros(18)
                q, W = self._controller_state()
                args = (pl.t_ns * 1e-9, self.ctl[0], self.ctl[1:4], pl.root.side == "right",
                        pl.free_floating, self.p, self.iv, np.int64(self.head_body),
                        self.head_off, self.ref_off, pl.ws, self._WR, self._Wp, self._row, tau)
                if self.vision is None:
                    combined_torque_k(pl.kt, q, W, *args)
                else:
                    combined_torque_est_k(pl.kt, q, W, self._vmode, self._vc, *args, np.zeros(3))
                    _joint_transforms(pl.kt, pl.q, pl.ws.R, pl.ws.ph)
                    world_frames(pl.kt, pl.ws, self._WR, self._Wp)
                log_step(pl.kt, pl.geo, pl.q, pl.qd, tau, pl.kernel_buffers().mode, pl.W_p_root, np.int64(self.head_body),
                         self.head_off, pl.root.side == "right", np.int64(pl.t_ns), self._WR, self._Wp, self.log,
                         self._log_n)
                pl.step(tau=tau)
                self._refresh_tree()
            else:
                b = pl.kernel_buffers()
                code, k, used = run_chunk(
                    pl.kt, pl.geo, pl.q, pl.qd, b.mode, b.fs, pl.W_p_root, self.ctl, self.p, self.iv,
                    np.int64(self.head_body), self.head_off, self.ref_off, pl.root.side == "right",
                    np.int64(pl.t_ns), np.int64(pl.dt_ns), np.int64(n), pl.ws, pl.cw, b.free_buf, b.books,
                    b.ev, b.evn, b.forces, self._ev_all, self._ev_all_n, self.log, self._log_n, self._tau,
                    self._WR, self._Wp, self._row, self._vmode, self._vW, self._vc, self._qc)
                pl.absorb_steps(n_steps=int(k), events=self._ev_all[: int(self._ev_all_n[0])], code=int(code),
                                used=float(used), tau=self._tau.copy())
                self._ev_all_n[0] = 0
                if code != C.R_DONE:
                    self._refresh_tree()
            self._after_step()
            pl.check_books_if_due()
            if est is not None and not est.lost:
                self.feedback.on_estimate(est.t_ns, est.W_p_H)
                self._sync_feedback()
            if progress is not None:
                progress(pl.t_ns)
        if self.vision is not None and not interrupted and pl.t_ns >= self._next_vision:
            # the camera also sees the final state (as the vision node does): statistics only
            self._vision_now()
        return LoopResult(plant=pl, log=self.log[: int(self._log_n[0])].copy(), interrupted=interrupted,
                          vision=self.vision.stats() if self.vision is not None else None)
