"""The hybrid plant: the humanoid with contact, advanced one sampling period at a time.

Pipeline of one :meth:`Plant.step` (each stage in :mod:`biped_sim.contact`, compiled):

1. kinematics (joint transforms, world frames of the contact points),
2. contact detection and mode selection decided from forces (lift-off, tiptoe,
   stick/slip, stop release) at the start state,
3. forces: Eq. 15 with the contact and stop constraints, solved at every RK4 stage,
4. integration (RK4) with event location inside the step (touchdown, heel strike,
   slip reversal, stop hit) and perfectly plastic impacts at the events,
5. support exchange (re-rooting, :mod:`biped_sim.reroot`) when the contacting foot
   sticks, and fall detection.

Time is integer nanoseconds of simulated time.  The plant never hides a fall: once
``fallen`` is set, further steps raise :class:`~biped_sim.errors.PlantFallen`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import contact as C
from . import kernel as K
from .energy import link_energies_packed
from .errors import BipedSimError, ConfigError, StateError
from .kinematics import forward_kinematics, point_position
from .model import Model
from .reroot import reroot_k
from .tree import KinematicTree, Root, other


class PlantFallen(BipedSimError):
    """A step was requested after the run ended (fall, flight or a non-finite state)."""


@dataclass(frozen=True)
class Event:
    """A hybrid event at simulated time ``t_ns``: kind (see contact.EVENT_NAMES plus
    'exchange', 'repivot', 'fall'), the foot side it concerns and a detail string."""
    t_ns: int
    kind: str
    side: str
    detail: str = ""


def ground_point_k(tree, kt, q, ws, cw, name: str) -> np.ndarray:
    """A named point (3,) [m] of ``tree`` in its ground frame (the world less W_p_root), from
    the compiled world frames of ``q`` (:func:`biped_sim.contact.frames_at`, in the
    workspaces ``ws``, ``cw``; ``kt`` the packed tree): what :meth:`Plant.point` adds
    W_p_root to, and what a replay of the plant's states must compute to publish the same
    numbers (:class:`vla_biped.nodes.loop_bag.TracedPlant`)."""
    C.frames_at(kt, q, ws, cw)
    b, off = tree.point(name)
    return cw.Wp[b] + cw.WR[b] @ np.asarray(off, dtype=float)


class StepRecords(NamedTuple):
    """The records the compiled hybrid step ``contact.advance(kt, geo, hs, tau, dt, sc)``
    advances and writes (:class:`~biped_sim.contact.HybridState`,
    :class:`~biped_sim.contact.Scratch`).  Owned by the :class:`Plant`; a compiled loop that
    steps it (``biped_control.loop.run_chunk``) hands the result back with
    :meth:`Plant.absorb_steps`."""
    hs: C.HybridState
    sc: C.Scratch


@dataclass(frozen=True)
class GaitMode:
    """Contact state of both feet.  support_contact: flat | toe | heel; support_slip:
    stick | slip; free_contact: air | toe | heel | flat; free_slip: stick | slip | none."""
    support_side: str
    support_contact: str
    support_slip: str
    free_contact: str
    free_slip: str

    @property
    def name(self) -> str:
        free = self.free_contact if self.free_contact == "air" else f"{self.free_contact}-{self.free_slip}"
        return f"{self.support_contact}-{self.support_slip}/{free}"


@dataclass(frozen=True)
class FallInfo:
    """How a run ended before its duration.  ``simulator``: the simulator failed (event
    chatter, a singular system, a non-finite state, energy books that stopped closing, a
    wall-clock budget): a defect of ours, never a result about the robot, and reported as
    such (event kind ``simulator_failure``); otherwise the robot fell (kind ``fall``)."""
    t_ns: int
    reason: str
    simulator: bool = False


@dataclass(frozen=True)
class SupportPull:
    """What the rooted support held (``simulation.support_model: rooted``): the time its
    normal force pulled [s], the pull impulse integral(-N_sup dt) over that time [N s], the
    most negative normal force [N] (0 if it never pulled) and the number of pull episodes."""
    time_s: float
    impulse_ns: float
    min_force_n: float
    episodes: int


@dataclass
class EnergyBooks:
    """Energy integrated over the run [J] (Eq. 25 and the losses of the model card)."""
    input: float = 0.0            # E_input, sum of tau_i q_dot_i dt
    viscous: float = 0.0          # joint viscous friction (D of Eq. 15)
    friction: float = 0.0         # Coulomb sliding friction at the floor
    impact: float = 0.0           # plastic impacts at the floor
    stop_impact: float = 0.0      # plastic impacts at joint range stops
    constraint_work: float = 0.0  # work of contact constraint forces (Baumgarte drift; ~0)
    stop_work: float = 0.0        # work of stop constraint forces (~0)

    def losses(self) -> float:
        return (self.viscous + self.friction + self.impact + self.stop_impact
                - self.constraint_work - self.stop_work)


@dataclass(frozen=True)
class StopSpec:
    joint: str      # anatomical joint name
    limit: float    # anatomical limit [rad]
    upper: bool     # True: angle <= limit


def stop_specs(cfg) -> list[StopSpec]:
    out = []
    ks = cfg.choice("knee_stop")
    if ks is not None:
        out += [StopSpec("left_knee", float(ks), True), StopSpec("right_knee", float(ks), True)]
    kf = cfg.choice("knee_flexion_stop")
    if kf is not None:
        out += [StopSpec("left_knee", float(kf), False), StopSpec("right_knee", float(kf), False)]
    tt = cfg.choice("tiptoe_stop")
    if tt is not None:
        # the support foot's rotation about its toe (or heel) from flat, the tree's "pivot"
        # coordinate; it only ever turns one way from flat (the other sole point would enter
        # the floor), so one symmetric pair serves the toe and the heel pivot alike
        out += [StopSpec("pivot", -float(tt), False), StopSpec("pivot", float(tt), True)]
    hr = cfg.choice("hip_range")
    if hr is not None:
        for side in ("left", "right"):
            out += [StopSpec(f"{side}_hip", float(hr[0]), False), StopSpec(f"{side}_hip", float(hr[1]), True)]
    ar = cfg.choice("ankle_range")
    if ar is not None:
        for side in ("left", "right"):
            out += [StopSpec(f"{side}_ankle", float(ar[0]), False), StopSpec(f"{side}_ankle", float(ar[1]), True)]
    wr = cfg.choice("waist_range")
    if wr is not None:
        out += [StopSpec("waist", float(wr[0]), False), StopSpec("waist", float(wr[1]), True)]
    if len(out) > C.MAX_STOPS:
        raise ConfigError("open_choices", f"at most {C.MAX_STOPS} joint stops, got {len(out)}", len(out))
    return out


def make_geo(model: Model, tree: KinematicTree, stops: list[StopSpec]):
    """Compiled-kernel geometry of the contacts, stops and fall checks for one tree."""
    cfg = model.config
    s, f = tree.root.side, other(tree.root.side)
    pts_free = np.array([tree.point(f"{f}_toe")[1], tree.point(f"{f}_heel")[1]])
    pts_sup = np.array([tree.point(f"{s}_toe")[1], tree.point(f"{s}_heel")[1]])
    idx, lim, sgn = [], [], []
    for st in stops:
        i = tree.joint_names.index(st.joint)
        sign = tree.sign[i]
        # tree angle = sign * anatomical; an anatomical upper bound becomes a lower one when sign = -1
        upper = st.upper if sign > 0 else not st.upper
        idx.append(i)
        lim.append(sign * st.limit)
        sgn.append(-1.0 if upper else 1.0)
    pad = C.MAX_STOPS - len(idx)
    check_body = list(range(2, tree.n))
    check_off = [np.zeros(3)] * len(check_body)
    for hb in (13, 16):
        check_body.append(hb)
        check_off.append(tree.com[hb] * 2.0)  # fingertip: the COM is at half the hand
    head_b, head_off = tree.point("head_top")
    check_body.append(head_b)
    check_off.append(np.array(head_off))
    return C.Geo(
        foot_body=np.int64(7), sup_body=np.int64(1), pts_free=np.ascontiguousarray(pts_free),
        pts_sup=np.ascontiguousarray(pts_sup), foot_len=float(cfg.choice("foot_length")),
        pivot_is_toe=tree.root.pivot == "toe", mu_s=float(cfg.mu_static), mu_k=float(cfg.mu_kinetic),
        alpha=float(cfg.stabilization_rate), n_stops=np.int64(len(idx)),
        stop_idx=np.array(idx + [0] * pad, dtype=np.int64), stop_lim=np.array(lim + [0.0] * pad),
        stop_sign=np.array(sgn + [1.0] * pad),
        check_body=np.array(check_body, dtype=np.int64), check_off=np.ascontiguousarray(np.array(check_off)),
        head_body=np.int64(head_b), head_off=np.array(head_off, dtype=float),
        fall_head_z=float(cfg.fall_head_height),
        need_airborne=bool(cfg.choice("exchange_requires_airborne")),
        clearance=float(cfg.airborne_clearance),
        stop_k=float(cfg.choice("stop_stiffness")) if cfg.choice("stop_model") == "spring" else 0.0,
        stop_c=float(cfg.choice("stop_damping")),
        rooted=cfg.support_model == "rooted",
        integrator=np.int64(C.INTEGRATORS[cfg.integrator]),
        sub_tol=float(cfg.substep_tolerance or 0.0),
    )


def initial_state(model: Model) -> tuple[Root, np.ndarray, np.ndarray, np.ndarray]:
    """(root, q, qd, W_p_root) of the configured start: support foot flat and sticking,
    the free leg at the configured anatomical angles, zero velocity."""
    cfg = model.config
    root = Root(side=cfg.support_side, pivot="toe")
    t = model.tree(root)
    s, f = root.side, other(root.side)
    anat = {f"{f}_hip": cfg.choice("initial_free_hip"), f"{f}_knee": cfg.choice("initial_free_knee"),
            f"{f}_ankle": cfg.choice("initial_free_ankle"), f"{s}_ankle": cfg.choice("initial_lean")}
    q = np.zeros(t.n)
    for i in range(2, t.n):
        q[i] = t.sign[i] * float(anat.get(t.joint_names[i], 0.0))
    W_p_root = np.array(t.W_p_root0, dtype=float)
    fr = forward_kinematics(t, q=q, W_p_root=W_p_root)
    for pt in ("toe", "heel"):
        z = point_position(t, q=q, point=f"{f}_{pt}", frames=fr)[2]
        if z <= 0.0:
            raise ConfigError("open_choices.initial_free_hip",
                              f"the initial free {pt} is {z:.4g} m, not above the floor; lift the free leg", z)
    return root, q, np.zeros(t.n), W_p_root


class Plant:
    """The hybrid humanoid.  ``step(tau=...)`` advances one sampling period.

    Public state: ``t_ns``, ``root`` (support side and pivot), ``q``, ``qd`` (tree order,
    n = 18), ``W_p_root``, ``events``, ``books``, ``fallen``, ``steps`` (support exchanges).
    """

    def __init__(self, model: Model, *, state=None):
        self.model = model
        cfg = model.config
        self.dt_ns = cfg.sampling_time_ns
        self.stops = stop_specs(cfg)
        root, q, qd, W_p_root = state if state is not None else initial_state(model)
        self.t_ns = 0
        self.events: list[Event] = []
        self._books = EnergyBooks()
        self._books_stale = False
        self.fallen: FallInfo | None = None
        self.steps = 0
        self.exchange_times_ns: list[int] = []
        self.support_positions: list[float] = []
        self.min_step_ns = int(round(float(cfg.choice("min_step_time")) * 1e9))
        # the hybrid state and the step's scratch (contact.state): mode, fs, books and the
        # scratch's buffers are the same arrays for the plant's whole life; q, qd and the
        # workspaces are replaced by _set_root
        self._hs = C.HybridState(q=None, qd=None, mode=np.zeros(C.MODE_LEN, dtype=np.int64), fs=np.zeros(C.FS_LEN),
                                 books=np.zeros(C.B_LEN))
        self._sc = C.scratch(model.tree(root).n)
        self.modes = C.Modes(self._hs.mode)   # the contact mode by name
        self._pending_exchange = False
        self._event_fields: dict = {}       # _decode_event's root -> (kind, arg) -> fields
        self.on_exchange = None   # callback(plant, t_ns) run just before a re-rooting exchange
        self._per_root: dict = {}           # _set_root's (kt, geo, scratch) of each root met
        self._set_root(root, q, qd, W_p_root)
        # the airborne rule counts from the start too: the free foot must first clear the floor
        f = other(root.side)
        self.modes.airborne = int(min(self.point(f"{f}_toe")[2], self.point(f"{f}_heel")[2])
                                  > self.model.config.airborne_clearance)
        self.support_positions.append(self._support_y())
        self.E_Q0 = self.mechanical_energy()
        self._last_finite = (self.q.copy(), self.qd.copy())

    # ------------------------------------------------------------------ tree management
    def _set_root(self, root: Root, q, qd, W_p_root):
        self.root = root
        self.tree = self.model.tree(root)
        got = self._per_root.get(root)
        if got is None:
            # made once per root (a walk meets four): making a record costs 0.1-0.2 ms (its
            # compiled constructor is typed in Python), five of them at every exchange
            # and repivot otherwise; the step-size control's counts are kept over the run
            # (one array across trees)
            sc = self._sc._replace(ws=K.workspace(self.tree.n),
                                   cw=C.cworkspace(self.tree.n)._replace(stats=self._sc.cw.stats))
            got = self._per_root[root] = (K.pack(self.tree), make_geo(self.model, self.tree, self.stops), sc)
        else:
            # the frames and event values a kept workspace caches are of its last state
            # (compared by coordinates, not by time): forget them
            got[2].cw.fvalid[0] = 0
            got[2].cw.gvalid[0] = 0
        self.kt, self.geo, self._sc = got
        self.q = np.ascontiguousarray(q, dtype=float).copy()
        self.qd = np.ascontiguousarray(qd, dtype=float).copy()
        self.W_p_root = np.array(W_p_root, dtype=float)
        self._hs.fs[C.FS_ROOTZ] = self.W_p_root[2]
        # active stops: by tree index, from the anatomical identity
        self._stop_index = {(st.joint, st.upper): k for k, st in enumerate(self.stops)}

    def _support_y(self) -> float:
        return float(self.point(f"{self.root.side}_ankle")[1])

    def _frames_k(self) -> tuple[np.ndarray, np.ndarray]:
        """The compiled world frames (WR (n, 3, 3), Wp (n, 3); ground frame at the origin) of
        the current state, as the step computes them (:func:`biped_sim.contact.frames_at`:
        kept with the coordinates they belong to).  Views of the workspace."""
        C.frames_at(self.kt, self.q, self._sc.ws, self._sc.cw)
        return self._sc.cw.WR, self._sc.cw.Wp

    # ------------------------------------------------------------------ state queries
    @property
    def t(self) -> float:
        return self.t_ns * 1e-9

    q = property(lambda self: self._hs.q, lambda self, v: self._set_state(q=v),
                 doc="Generalised coordinates (n,) in the current tree's order (``HybridState.q``).")
    qd = property(lambda self: self._hs.qd, lambda self, v: self._set_state(qd=v),
                  doc="Their rates (n,) (``HybridState.qd``).")

    def _set_state(self, **fields) -> None:
        """Rebind fields of the hybrid state record (the arrays given, not copies)."""
        self._hs = self._hs._replace(**fields)

    def kernel_buffers(self) -> StepRecords:
        """The compiled step's records (see :class:`StepRecords`), for compiled code that
        steps or logs this plant.  A re-rooting replaces q, qd and the workspaces (the
        other arrays are the plant's for its whole life): fetch them again after a step
        was handed back."""
        return StepRecords(self._hs, self._sc)

    @property
    def pending_exchange(self) -> bool:
        """True while an exchange waits for ``min_step_time``: it is decided at the end of
        every step, so a caller must then step one period at a time (:meth:`step`)."""
        return self._pending_exchange

    @property
    def free_floating(self) -> bool:
        """True when the free foot touches nothing (no toe, no heel contact)."""
        return not self.modes.free_contact

    def mode_key(self) -> tuple:
        """A hashable key that changes whenever the contact mode or the pivot does."""
        return self._hs.mode.tobytes(), self.root.pivot

    def gait_mode(self) -> GaitMode:
        m = self.modes
        sc = self.root.pivot if m.support_point else "flat"
        ss = "slip" if m.support_slipping == 1 else "stick"
        ct, ch = m.free_toe == 1, m.free_heel == 1
        fc = "flat" if ct and ch else "toe" if ct else "heel" if ch else "air"
        fsl = "none" if fc == "air" else ("slip" if m.free_tangential == C.SLIP else "stick")
        return GaitMode(self.root.side, sc, ss, fc, fsl)

    def integrator_stats(self) -> dict:
        """The step-size control over the run (``simulation.substep_tolerance``): intervals
        halved and steps' intervals that ended shortened, the largest error estimate of a full
        interval [rad/s, m/s] and how many full intervals exceeded 1e-3, 1e-2, 1e-1 and 1; and
        the step's work over the run: contact solves (dynamics stages: the scheme's stages per
        interval, plus the force checks' and impacts' re-solves and the event location's
        re-integrations) and event-function evaluations."""
        st = self._sc.cw.stats
        return {"halvings": int(st[C.ST_HALVINGS]), "shortened_intervals": int(st[C.ST_SHORT]),
                "max_error_estimate": float(st[C.ST_MAX_ERR]),
                "intervals_over": {f"{lim:g}": int(st[C.ST_OVER + b]) for b, lim in enumerate((1e-3, 1e-2, 1e-1, 1.0))},
                "contact_solves": int(st[C.ST_STAGES]), "event_evaluations": int(st[C.ST_EVALS])}

    def contact_forces(self) -> dict:
        """Forces at the start of the last step [N]: support normal/tangential, its heel/toe
        split, the free foot's toe/heel normal and tangential forces (ground on the robot)."""
        F = self._sc.forces_out
        return {"support_normal": F[C.F_NSUP], "support_tangential": F[C.F_FSUP],
                "support_heel_normal": F[C.F_NHEEL], "support_toe_normal": F[C.F_NTOE],
                "free_toe_normal": F[C.F_LN], "free_heel_normal": F[C.F_LN + 1],
                "free_toe_tangential": F[C.F_LT], "free_heel_tangential": F[C.F_LT + 1]}

    def link_energies(self):
        return link_energies_packed(self.kt, q=self.q, qd=self.qd, W_p_root=self.W_p_root)

    def mechanical_energy(self) -> float:
        return self.link_energies().E_Q

    def point(self, name: str) -> np.ndarray:
        """World position (3,) [m] of a named point (head_top, left_toe, ...): from the step's
        compiled frames (:func:`biped_sim.kinematics.point_position` to rounding)."""
        return self.W_p_root + self._ground_point(name)

    def _ground_point(self, name: str) -> np.ndarray:
        """A named point (3,) [m] in the tree's ground frame (the world less W_p_root)."""
        return ground_point_k(self.tree, self.kt, self.q, self._sc.ws, self._sc.cw, name)

    def anatomical(self) -> tuple[tuple, np.ndarray, np.ndarray]:
        """(joint names, angles [rad], rates [rad/s]) of the 16 anatomical joints, pelvis-outward."""
        t = self.tree
        names = tuple(t.joint_names[2:])
        return names, t.sign[2:] * self.q[2:], t.sign[2:] * self.qd[2:]

    # ------------------------------------------------------------------ stepping
    def step(self, *, tau) -> None:
        """Advance one sampling period under the generalised torques ``tau`` (n,) in the
        current tree's order (tau[0] = tau[1] = 0: the slip and pivot joints are passive)."""
        tau = self._check_tau(tau)
        self._sc.evn[0] = 0
        code, used = C.advance(self.kt, self.geo, self._hs, tau, self.dt_ns * 1e-9, self._sc)
        self.finish_advance(code=code, used=used, tau=tau)

    def finish_advance(self, *, code: int, used: float, tau: np.ndarray) -> None:
        """The rest of :meth:`step` after its first ``advance()`` of the period (``code``,
        ``used``) on :meth:`kernel_buffers` under ``tau``: take its events, then
        :meth:`finish_step`.  Compiled code that makes that call itself (the plant node's
        ``plant_period``) hands the period back here."""
        if code == C.R_DONE and self._sc.evn[0] == 0 and not self._pending_exchange:
            # most periods: what finish_step does of a whole, quiet period
            self.t_ns += self.dt_ns
            self._sync_books()
            self._last_finite = (self.q.copy(), self.qd.copy())
            return
        self._collect_events(self.t_ns, 0.0)
        self.finish_step(code=code, used=used, tau=tau)

    def _check_tau(self, tau) -> np.ndarray:
        if self.fallen is not None:
            raise PlantFallen(f"the run ended at t = {self.fallen.t_ns * 1e-9:.4f} s: {self.fallen.reason}")
        tau = np.ascontiguousarray(tau, dtype=float)
        if tau.shape != (self.tree.n,):
            raise StateError(f"tau must have shape ({self.tree.n},), got {tau.shape}")
        if tau[0] != 0.0 or tau[1] != 0.0:
            raise StateError(f"tau[0] (slip) and tau[1] (pivot) must be 0, got {tau[0]!r}, {tau[1]!r}")
        return tau

    def finish_step(self, *, code: int, used: float, tau: np.ndarray) -> None:
        """Act on what the kernel's advance() returned after ``used`` seconds of the current
        step (exchange, repivot, lift-off, fall) and integrate the rest of the step.
        The compiled closed loop (biped_control.loop) calls this when it hands a step back."""
        dt = self.dt_ns * 1e-9
        t0_ns = self.t_ns
        elapsed = used
        for _ in range(32):
            t_now = t0_ns + int(round(elapsed * 1e9))
            remaining = dt - elapsed
            if code == C.R_DONE:
                # a deferred exchange needs the free foot still on the floor: one that lifted
                # off meanwhile (at a period's start) would root the tree at a foot in the air
                # and drop its velocity unbooked (seen: 24.5 J, a pivot falling at 0.96 m/s)
                if self._pending_exchange and self.modes.free_contact and self._exchange_allowed(t_now):
                    self._exchange(t_now, reason="stick")
                break
            if code == C.R_EXCHANGE:
                if self._exchange_allowed(t_now):
                    self._exchange(t_now, reason="stick")
                else:
                    self._pending_exchange = True
            elif code == C.R_REPIVOT:
                self._repivot(t_now)
            elif code == C.R_SUP_LIFTOFF:      # unilateral support model only
                if self.modes.free_contact:
                    self._exchange(t_now, reason="support lift-off")
                else:
                    self._fall(t_now, "flight: the support foot left the floor with no other contact")
                    break
            elif code in (C.R_FALL_LINK, C.R_FALL_HEAD):
                self.t_ns = t0_ns + self.dt_ns
                self._sync_books()
                self._fall(self.t_ns, self._fall_reason(code))
                return
            elif code == C.R_NONFINITE:
                self.q, self.qd = self._last_finite[0].copy(), self._last_finite[1].copy()
                self.simulator_failure(t_now, "non-finite state (the last finite state is kept)")
                break
            elif code == C.R_SINGULAR:
                self.simulator_failure(t_now, "singular contact system (the constraint rows lost rank)")
                break
            else:
                self.simulator_failure(t_now, "too many events inside one step")
                break
            if remaining <= 1e-15:
                break
            self._sc.evn[0] = 0
            code, used = C.advance(self.kt, self.geo, self._hs, tau, remaining, self._sc)
            self._collect_events(t0_ns, elapsed)
            elapsed += used
        self.t_ns = t0_ns + self.dt_ns
        self._sync_books()
        if not self.modes.free_contact:
            self._pending_exchange = False
        self._last_finite = (self.q.copy(), self.qd.copy())

    def absorb_steps(self, *, n_steps: int, events: np.ndarray, code: int, used: float, tau: np.ndarray) -> None:
        """Take over after compiled code advanced this plant's state in place through
        :meth:`kernel_buffers`: ``n_steps`` whole periods done, ``events`` rows (t_ns, kind,
        arg) of what they met (times already absolute [ns]); if ``code`` is not
        ``C.R_DONE`` the next period was stopped after ``used`` seconds under the torque
        ``tau`` and is finished here exactly as :meth:`step` would."""
        self.t_ns += int(n_steps) * self.dt_ns
        self.record_events(events)
        if code != C.R_DONE:
            self.finish_step(code=int(code), used=float(used), tau=tau)
        else:
            self._sync_books()
        self._last_finite = (self.q.copy(), self.qd.copy())

    def _fall_reason(self, code) -> str:
        if code == C.R_FALL_HEAD:
            return (f"head top {self.point('head_top')[2]:.3f} m below the fall height "
                    f"{self.model.config.fall_head_height} m")
        fr = forward_kinematics(self.tree, q=self.q, W_p_root=self.W_p_root)
        low = int(np.argmin(fr.W_p[2:, 2])) + 2
        return f"link {self.tree.body_names[low]} touched the floor"

    @property
    def books(self) -> EnergyBooks:
        """The energy books at the current state (Eqs. 25-29: input and losses [J])."""
        if self._books_stale:
            self._take_books()
        return self._books

    def _sync_books(self):
        # the kernel's books changed: an EnergyBooks is made when next asked for (most
        # periods' books are never read)
        self._books_stale = True

    def _take_books(self):
        self._books_stale = False
        b = self._hs.books
        self._books = EnergyBooks(input=b[C.B_INPUT], viscous=b[C.B_VISC], friction=b[C.B_FRIC],
                                 impact=b[C.B_IMPACT], stop_impact=b[C.B_STOPIMP],
                                 constraint_work=b[C.B_CON], stop_work=b[C.B_STOP])

    def _collect_events(self, t0_ns: int, elapsed: float):
        ev = self._sc.ev
        for i in range(int(self._sc.evn[0])):
            kind, arg, t = int(ev[i, 0]), int(ev[i, 1]), ev[i, 2]
            self.events.append(self._decode_event(t0_ns + int(round((elapsed + t) * 1e9)), kind, arg))

    def record_events(self, rows: np.ndarray) -> None:
        """Append the kernel events ``rows`` (t_ns, kind, arg), met with the current root."""
        # one decoding per (kind, arg) of this root, and Python ints from one tolist(): a walk
        # records about 6000 events, 2-3 us each through _decode_event
        fields_of = self._event_fields.setdefault(self.root, {})
        append = self.events.append
        for t_ns, kind, arg in rows.tolist():
            append(Event(t_ns, *self._fields(fields_of, kind, arg)))

    def _decode_event(self, t_ns: int, kind: int, arg: int) -> Event:
        """The one decoder of a kernel event (``C.EVENT_NAMES``) into an :class:`Event`.
        What it says depends on the kind, its argument and the root only, so it is worked
        out once per such triple (a walk meets a few dozen, hundreds of times each)."""
        return Event(t_ns, *self._fields(self._event_fields.setdefault(self.root, {}), kind, arg))

    def _fields(self, fields_of: dict, kind: int, arg: int) -> tuple[str, str, str]:
        """An event's (kind, side, detail), from ``fields_of`` (this root's decoded events)
        or decoded now and kept there."""
        fields = fields_of.get((kind, arg))
        if fields is None:
            fields = fields_of[(kind, arg)] = self._event_text(kind, arg)
        return fields

    def _event_text(self, kind: int, arg: int) -> tuple[str, str, str]:
        """(kind name, side, detail) of a kernel event met with the current root."""
        name = C.EVENT_NAMES.get(kind, str(kind))
        side = self.root.side if name.startswith("support") else other(self.root.side)
        detail = ""
        if name in ("touchdown", "liftoff", "free_stick"):
            detail = ("toe", "heel")[arg]
        elif name.startswith("stop"):
            st = self.stops[arg]
            detail = f"{st.joint} {'<=' if st.upper else '>='} {st.limit}"
            side = st.joint.split("_")[0] if "_" in st.joint else ""
        elif name.endswith("slip"):
            detail = f"sign {arg:+d}"
        elif name == "support_point":
            detail = self.root.pivot
        elif name == "inconsistent_contact":
            detail = C.INCONSISTENT_DETAIL[arg]
        return name, side, detail

    def _exchange_allowed(self, t_ns: int) -> bool:
        last = self.exchange_times_ns[-1] if self.exchange_times_ns else 0
        return t_ns - last >= self.min_step_ns

    def _fall(self, t_ns: int, reason: str):
        self.fallen = FallInfo(t_ns=t_ns, reason=reason)
        self.events.append(Event(t_ns, "fall", self.root.side, reason))

    def simulator_failure(self, t_ns: int, reason: str):
        """End the run because the simulator failed (see :class:`FallInfo`)."""
        self.fallen = FallInfo(t_ns=t_ns, reason=reason, simulator=True)
        self.events.append(Event(t_ns, "simulator_failure", self.root.side, reason))

    @property
    def robot_fell(self) -> bool:
        return self.fallen is not None and not self.fallen.simulator

    @property
    def support_pull(self) -> SupportPull:
        b = self._hs.books
        return SupportPull(time_s=float(b[C.B_PULLT]), impulse_ns=float(b[C.B_PULLI]),
                           min_force_n=float(b[C.B_PULLMIN]),
                           episodes=sum(1 for e in self.events if e.kind == "support_pull"))

    def energy_residual(self) -> float:
        """E_input - (E_Q - E_Q0) - losses [J]: zero up to the integration error."""
        return self.books.input - (self.mechanical_energy() - self.E_Q0) - self.books.losses()

    #: the energy books are checked at every whole second of simulated time (by the
    #: in-process loop and the plant node alike, so that both end a diverging run alike)
    BOOK_CHECK_NS = 1_000_000_000

    def check_books_if_due(self) -> bool:
        if self.t_ns % self.BOOK_CHECK_NS == 0:
            return self.check_books()
        return True

    def check_books(self) -> bool:
        """End the run as a simulator failure if the energy books stopped closing.

        The books close to ~1e-6 J without torque and ~1e-3 of the input with it (tested);
        a residual beyond 1 J + 1 % of everything booked means the state diverged (seen:
        1e45 J with negative losses) and the run is no longer a result.  Returns True if
        the books still close."""
        if self.fallen is not None:
            return True
        b = self.books
        scale = abs(b.input) + b.viscous + b.friction + b.impact + b.stop_impact + abs(self.E_Q0)
        res = self.energy_residual()
        if math.isfinite(res) and abs(res) <= 1.0 + 0.01 * scale:
            return True
        self.simulator_failure(self.t_ns, f"energy books stopped closing (residual {res:.3g} J against "
                                          f"{scale:.3g} J booked)")
        return False

    def _exchange(self, t_ns: int, *, reason: str):
        """The contacting foot becomes the support foot (re-rooting at it)."""
        if self.on_exchange is not None:
            self.on_exchange(self, t_ns)
        old = C.Modes(self._hs.mode.copy())
        ct, ch = old.free_toe == 1, old.free_heel == 1
        new_side = other(self.root.side)
        pivot = "heel" if (ch and not ct) else "toe"
        old_flat = old.support_point == 0
        old_pivot = self.root.pivot
        old_slip, old_ss = old.support_slipping, old.support_slip_sign
        new_tree = self.model.tree(Root(new_side, pivot))
        WR, Wp = self._frames_k()
        rr = reroot_k(self.tree, new_tree, kt=self.kt, q=self.q, qd=self.qd, W_p_root=self.W_p_root, WR=WR, Wp=Wp)
        stops_active = {k: old.stop(k) for k in range(len(self.stops))}
        self._set_root(Root(new_side, pivot), rr.q, rr.qd, rr.W_p_root)
        nm = C.Modes(np.zeros(C.MODE_LEN, dtype=np.int64))
        free_slipped = old.free_tangential == C.SLIP
        nm.support_point = 0 if (ct and ch) else 1
        nm.support_slipping = 1 if free_slipped else 0
        nm.support_slip_sign = old.free_slip_sign if free_slipped else 0
        if reason == "support lift-off":
            # the old support just left the floor; like any free foot it must clear the
            # floor before it can become the support again (the airborne rule)
            nm.free_toe = nm.free_heel = 0
            nm.airborne = 0
            nm.just_left = 1
        else:
            nm.free_toe = 1 if (old_flat or old_pivot == "toe") else 0
            nm.free_heel = 1 if (old_flat or old_pivot == "heel") else 0
            nm.free_tangential = C.SLIP if old_slip else C.STICK
            nm.free_slip_sign = old_ss if old_slip else 0
            nm.stick_point = 0 if nm.free_toe else 1
            nm.airborne = 0
        for k, act in stops_active.items():
            nm.set_stop(k, act)
        self._hs.mode[:] = nm.a
        if nm.free_tangential == C.STICK and nm.free_contact:
            pt = "toe" if nm.stick_point == 0 else "heel"
            # anchor in the new tree's ground frame
            self._hs.fs[C.FS_ANCHOR] = float(self._ground_point(f"{other(new_side)}_{pt}")[1])
        self._pending_exchange = False
        self.steps += 1
        self.exchange_times_ns.append(t_ns)
        self.support_positions.append(self._support_y())
        self.events.append(Event(t_ns, "exchange", new_side, f"{reason}; pivot {pivot}; "
                                 f"lost pivot vz {rr.lost_pivot_vz:.2e} m/s"))

    def _repivot(self, t_ns: int):
        """The flat support foot rocks onto its other sole point: same foot, other pivot, q1 free."""
        hs = self._hs
        m = hs.mode.copy()
        pivot = "heel" if self.root.pivot == "toe" else "toe"
        new_tree = self.model.tree(Root(self.root.side, pivot))
        WR, Wp = self._frames_k()
        rr = reroot_k(self.tree, new_tree, kt=self.kt, q=self.q, qd=self.qd, W_p_root=self.W_p_root, WR=WR, Wp=Wp)
        anchor_world = hs.fs[C.FS_ANCHOR] + self.W_p_root[1]
        self._set_root(Root(self.root.side, pivot), rr.q, rr.qd, rr.W_p_root)
        hs.mode[:] = m
        self.modes.support_point = 1
        hs.fs[C.FS_ANCHOR] = anchor_world - self.W_p_root[1]
        self.events.append(Event(t_ns, "repivot", self.root.side, pivot))
