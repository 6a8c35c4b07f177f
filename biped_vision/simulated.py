"""The simulated head camera of a walk: settings, the estimator on the simulation clock, and
its error statistics -- shared by the ``vision`` node and the in-process closed loop, so the
two produce the same estimates bit for bit.

Timing on the simulation's period grid (``dt_ns``, the sampling time): frame k is captured
at ``k / frame_rate`` (which must fall on the grid: the camera is triggered by the
controller's clock), rendered from the true head pose at that instant, and becomes
available at the first period at or after ``capture + latency``; the estimate is stamped
with its capture time.  :meth:`SimulatedVision.update` is called with the true head pose
at (at least) every capture instant and every release instant
(:meth:`SimulatedVision.next_call_ns` says when); calling it at other periods changes
nothing.

Frames: the head frame H of the estimator is the psi point of the controller (``head_top``
or ``head_centre``) with the head body's orientation; the camera sits at its origin.  Two
placements of the static 3-D target (:data:`TARGETS`):

* ``ahead`` (default): the camera looks along the head's forward axis
  (:class:`biped_vision.camera.CameraRig` defaults) at the default board 3 m ahead of the
  start at head height (:func:`biped_vision.camera.default_target`) -- what a walking robot
  looks at; it loses the target when the head turns away by more than ~30 deg;
* ``overhead``: the camera looks straight up (``H_R_C`` = identity: image x = head x, image y
  = head y, optical axis = head z) at the same board mounted face-down 1.5 m above the head's
  start (centre (0, 0, 3.2) m, its relief towards the floor) -- a ceiling marker, which
  stays in view however the head turns about the vertical.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

import numpy as np

from .camera import CameraRig, Target, default_target
from .errors import VisionConfigError
from .estimator import HeadPoseEstimator, PoseEstimate, pose_error

MODES = ("ideal", "camera")
POLICIES = ("hold", "predict")
TARGETS = ("ahead", "overhead")


def target_setup(name: str):
    """(CameraRig, Target) of a target placement (:data:`TARGETS`)."""
    if name == "ahead":
        return CameraRig(), default_target()
    if name == "overhead":
        c, s = 0.0, -1.0          # rotation by -90 deg about x: board -y (its face) -> world -z
        W_R_B = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        return CameraRig(H_R_C=np.eye(3)), Target.board(W_p_centre=(0.0, 0.0, 3.2), W_R_B=W_R_B,
                                                         name="ceiling board")
    raise VisionConfigError("vision.target", f"must be one of {TARGETS}", name)


@dataclass(frozen=True)
class VisionSettings:
    """What the controller's head measurement is.

    ``mode``: ``ideal`` (the true head pose, the paper's assumption) or ``camera`` (the
    simulated camera and model-based estimator).  Camera only: ``pixel_noise_px`` [px]
    (standard deviation of the pixel noise), ``frame_rate_hz`` [Hz] (1 / frame_rate a
    multiple of the sampling time), ``latency_s`` [s] (image to estimate), ``seed`` (of
    the pixel noise), ``policy`` (how the controller uses the estimate between frames and
    over lost frames: ``hold`` the last estimate, or ``predict`` it forward with the joint
    encoders -- see :class:`biped_control.head_feedback.HeadFeedback`), ``target`` (where the
    target is: :data:`TARGETS`).
    """
    mode: str = "ideal"
    pixel_noise_px: float = 0.5
    frame_rate_hz: float = 100.0
    latency_s: float = 0.02
    policy: str = "hold"
    seed: int = 0
    target: str = "ahead"

    @property
    def camera(self) -> bool:
        return self.mode == "camera"

    def validate(self, *, dt_ns: int) -> "VisionSettings":
        """Check every field (``dt_ns``: the sampling time [ns]); returns self.  Raises
        :class:`~biped_vision.errors.VisionConfigError` naming the field and value."""
        if self.mode not in MODES:
            raise VisionConfigError("vision.mode", f"must be one of {MODES}", self.mode)
        if self.target not in TARGETS:
            raise VisionConfigError("vision.target", f"must be one of {TARGETS}", self.target)
        if self.policy not in POLICIES:
            raise VisionConfigError("vision.policy", f"must be one of {POLICIES}", self.policy)
        real = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
        if not (real(self.pixel_noise_px) and self.pixel_noise_px >= 0.0):
            raise VisionConfigError("vision.pixel_noise_px", "must be >= 0 [px]", self.pixel_noise_px)
        if not (real(self.latency_s) and 0.0 <= self.latency_s <= 10.0):
            raise VisionConfigError("vision.latency_s", "must be in [0, 10] [s]", self.latency_s)
        if not (real(self.frame_rate_hz) and self.frame_rate_hz > 0.0):
            raise VisionConfigError("vision.frame_rate_hz", "must be > 0 [Hz]", self.frame_rate_hz)
        period = 1e9 / self.frame_rate_hz
        k = round(period / dt_ns)
        if k < 1 or abs(period - k * dt_ns) > 1e-6 * dt_ns:
            lo, hi = max(1, math.floor(period / dt_ns)), max(1, math.ceil(period / dt_ns))
            near = sorted({1e9 / (lo * dt_ns), 1e9 / (hi * dt_ns)})
            raise VisionConfigError(
                "vision.frame_rate_hz", f"1 / frame_rate must be a multiple of the sampling time "
                f"{dt_ns} ns (nearest rates: {', '.join(f'{r:.6g}' for r in near)} Hz)",
                self.frame_rate_hz)
        if not (isinstance(self.seed, numbers.Integral) and not isinstance(self.seed, bool)
                and self.seed >= 0):
            raise VisionConfigError("vision.seed", "must be an integer >= 0", self.seed)
        return self

    def as_dict(self) -> dict:
        d = asdict(self)
        if not self.camera:
            return {"mode": self.mode}
        return d


def release_ns(t_c: int, *, latency_ns: int, dt_ns: int) -> int:
    """The first period (a multiple of ``dt_ns``) at or after ``t_c + latency_ns`` [ns]: when
    the frame captured at ``t_c`` becomes available."""
    return -(-(int(t_c) + int(latency_ns)) // dt_ns) * dt_ns


def frame_period_ns(frame_rate_hz: float, *, dt_ns: int) -> int:
    """The camera's frame period [ns] on the period grid (``dt_ns``)."""
    return int(round(1e9 / frame_rate_hz / dt_ns)) * dt_ns


class SimulatedVision:
    """The camera + estimator of a walk on the simulation clock (see the module doc)."""

    def __init__(self, settings: VisionSettings, *, dt_ns: int):
        self.settings = settings.validate(dt_ns=dt_ns)
        if not settings.camera:
            raise VisionConfigError("vision.mode", "SimulatedVision needs mode 'camera'", settings.mode)
        self.dt_ns = int(dt_ns)
        self.frame_ns = frame_period_ns(settings.frame_rate_hz, dt_ns=self.dt_ns)
        rig, target = target_setup(settings.target)
        self.est = HeadPoseEstimator(rig=rig, target=target, frame_rate_hz=settings.frame_rate_hz,
                                     latency_s=settings.latency_s, pixel_noise_px=settings.pixel_noise_px,
                                     seed=settings.seed)
        self._truth = {}            # capture time -> (W_R_H, W_p_H) of the frames not yet out
        self.frames = 0
        self.lost = 0
        self.lost_reasons: dict[str, int] = {}
        self._err = []              # (t_c, pose_error (6), NEES or nan) of the good estimates

    def is_capture(self, t_ns: int) -> bool:
        return int(t_ns) % self.frame_ns == 0

    def release_ns(self, t_c: int) -> int:
        """The period at which the frame captured at ``t_c`` becomes available."""
        return release_ns(t_c, latency_ns=self.est.latency_ns, dt_ns=self.dt_ns)

    def next_call_ns(self, after_ns: int) -> int:
        """The first instant > ``after_ns`` at which :meth:`update` must be called."""
        nxt = (after_ns // self.frame_ns + 1) * self.frame_ns
        for t_c in self._truth:
            r = self.release_ns(t_c)
            if after_ns < r < nxt:
                nxt = r
        return nxt

    def update(self, *, t_ns: int, W_R_H, W_p_H) -> PoseEstimate | None:
        """The camera at ``t_ns`` [ns] with the true head pose (``W_R_H`` (3,3), ``W_p_H`` (3,)
        [m], world): the newest estimate that became available now, or None."""
        t = int(t_ns)
        if self.is_capture(t):
            self._truth[t] = (np.array(W_R_H, dtype=float), np.array(W_p_H, dtype=float))
        out = self.est.update(t_ns=t, W_R_H_true=W_R_H, W_p_H_true=W_p_H)
        if out is not None:
            # frames superseded before release are never returned: drop their truth too
            for t_c in [k for k in self._truth if k <= out.t_ns]:
                truth = self._truth.pop(t_c)
                if t_c == out.t_ns:
                    self._account(out, truth)
        return out

    def _account(self, est: PoseEstimate, truth):
        self.frames += 1
        if est.lost:
            self.lost += 1
            key = est.reason.split(":")[0]
            self.lost_reasons[key] = self.lost_reasons.get(key, 0) + 1
            return
        e = pose_error(W_R_H=est.W_R_H, W_p_H=est.W_p_H, W_R_H_ref=truth[0], W_p_H_ref=truth[1])
        try:
            nees = float(e @ np.linalg.solve(est.covariance, e)) if self.settings.pixel_noise_px > 0 else math.nan
        except np.linalg.LinAlgError:
            nees = math.nan
        self._err.append((est.t_ns, e, nees))

    def stats(self) -> dict:
        """Error statistics of the estimates delivered so far (summary.json ``vision``)."""
        s = self.settings
        out = dict(s.as_dict(), frames=self.frames, lost_frames=self.lost,
                   lost_reasons=dict(self.lost_reasons),
                   delay_s=(self.release_ns(0)) * 1e-9 + self.dt_ns * 1e-9)
        if self._err:
            E = np.array([e for _, e, _ in self._err])
            nees = np.array([v for _, _, v in self._err])
            pos, rot = E[:, :3], E[:, 3:]
            out.update(
                position_error_mean_m=[round(float(v), 6) for v in pos.mean(axis=0)],
                position_error_rms_m=[round(float(v), 6) for v in np.sqrt((pos ** 2).mean(axis=0))],
                position_error_max_m=round(float(np.linalg.norm(pos, axis=1).max()), 6),
                rotation_error_rms_deg=round(math.degrees(float(np.sqrt((rot ** 2).sum(axis=1).mean()))), 4),
                nees_mean=(round(float(np.nanmean(nees)), 3) if np.isfinite(nees).any() else None))
        else:
            out.update(position_error_mean_m=None, position_error_rms_m=None, position_error_max_m=None,
                       rotation_error_rms_deg=None, nees_mean=None)
        return out
