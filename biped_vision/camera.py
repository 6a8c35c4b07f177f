"""Pinhole camera on the robot's head, a static target in the world, and simulated frames.

The paper (section III.1, Eq. 16) takes the head pose psi(t) as "given directly"; it
cites a model-based visual pose estimator [13] for measuring it.  This module is the
image side of that estimator: a calibrated pinhole camera rigidly mounted on the
head observes the known 3-D model points of a static target; :func:`simulate_frame`
renders which points are visible and where they fall in the image, with Gaussian
pixel noise.  :mod:`biped_vision.estimator` inverts it.

Frames (see the project conventions):

* ``W`` world: x lateral (robot's right), y forward (walking direction), z up;
* ``H`` head: equal to ``W`` when the head is upright and facing forward;
* ``C`` camera: optical convention, +z along the optical axis, +x to the right of
  the image, +y down the image.

Pixel coordinates ``(u, v)`` [px]: u along the image x (columns), v along the image
y (rows); the image covers ``0 <= u < width`` and ``0 <= v < height``.
Units: SI (m, rad) except pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import VisionConfigError, VisionInputError

#: Rotation of the default camera frame in the head frame: columns are the camera
#: axes in head coordinates, C x = H +x, C y = H -z, C z (optical axis) = H +y.
H_R_C_FORWARD = np.array([[1.0, 0.0, 0.0],
                          [0.0, 0.0, 1.0],
                          [0.0, -1.0, 0.0]])
H_R_C_FORWARD.setflags(write=False)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def as_rotation(name: str, R, *, tol: float = 1e-6) -> np.ndarray:
    """``R`` as a float (3,3) rotation matrix; :class:`VisionInputError` naming ``name``
    when it has the wrong shape, non-finite entries, or is not orthonormal with det +1
    (to ``tol``).  Scalar arithmetic: a few microseconds, cheap enough per frame."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise VisionInputError(name, "must be a (3, 3) rotation matrix", R.shape)
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    err = max(abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0),
              abs(c * c + f * f + i * i - 1.0), abs(a * b + d * e + g * h),
              abs(a * c + d * f + g * i), abs(b * c + e * f + h * i))
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if not (err <= tol and det > 0.0):
        if not np.isfinite(R).all():
            raise VisionInputError(name, "has non-finite entries", R.tolist())
        raise VisionInputError(name, f"is not a rotation (|R^T R - I| = {err:.3g}, det = {det:.6g})",
                               R.tolist())
    return R


def as_vector3(name: str, p) -> np.ndarray:
    """``p`` as a finite float (3,) vector; :class:`VisionInputError` naming ``name`` otherwise."""
    p = np.asarray(p, dtype=np.float64)
    if p.shape != (3,):
        raise VisionInputError(name, "must be a (3,) vector", p.shape)
    x, y, z = p.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise VisionInputError(name, "has non-finite entries", [x, y, z])
    return p


def _as_points(name: str, P) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim == 1 and P.shape == (3,):
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != 3:
        raise VisionInputError(name, "must be an (N, 3) array of points [m]", P.shape)
    if not np.isfinite(P).all():
        raise VisionInputError(name, "has non-finite entries", int((~np.isfinite(P)).sum()))
    return P


@dataclass(frozen=True)
class Projection:
    """Result of projecting N points: ``uv`` (N,2) [px] (NaN where a point is not in
    front of the camera) and ``valid`` (N,) bool: in front (z > near) and inside the
    image.  Unpacks as ``uv, valid = camera.project(C_p=...)``."""
    uv: np.ndarray
    valid: np.ndarray

    def __iter__(self):
        return iter((self.uv, self.valid))


@dataclass(frozen=True, eq=False)
class CameraPose:
    """Pose of the camera in the world: ``W_R_C`` (3,3), ``W_p_C`` (3,) [m].
    Unpacks as ``W_R_C, W_p_C = rig.camera_pose(...)``."""
    W_R_C: np.ndarray
    W_p_C: np.ndarray

    def __iter__(self):
        return iter((self.W_R_C, self.W_p_C))


@dataclass(frozen=True)
class PinholeCamera:
    """Calibrated pinhole camera without distortion.

    ``fx``, ``fy`` focal lengths [px]; ``cx``, ``cy`` principal point [px];
    ``width``, ``height`` image size [px]; ``near`` [m]: points must lie further than
    this along the optical axis to be seen.  The default is a 640 x 480 camera with a
    77 deg x 62 deg field of view, wide enough to keep a 0.6 m target in view down to
    ~0.5 m range.
    """
    fx: float = 400.0
    fy: float = 400.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480
    near: float = 0.05

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy", "near"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise VisionConfigError(f"camera.{name}", "must be a finite number", v)
            object.__setattr__(self, name, float(v))
        for name in ("fx", "fy", "near"):
            if getattr(self, name) <= 0.0:
                raise VisionConfigError(f"camera.{name}", "must be > 0", getattr(self, name))
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v <= 0:
                raise VisionConfigError(f"camera.{name}", "must be a positive integer [px]", v)
            object.__setattr__(self, name, int(v))

    @property
    def fov_rad(self) -> tuple[float, float]:
        """Horizontal and vertical field of view [rad] for a centred principal point."""
        return (2.0 * np.arctan(0.5 * self.width / self.fx),
                2.0 * np.arctan(0.5 * self.height / self.fy))

    def project(self, *, C_p) -> Projection:
        """Project points ``C_p`` (N,3) [m] given in the camera frame C.

        Returns :class:`Projection`: ``uv`` (N,2) [px], ``u = fx x/z + cx``,
        ``v = fy y/z + cy`` (NaN where ``z <= near``), and ``valid`` (N,) bool: in front
        of the camera and inside ``[0, width) x [0, height)``.
        """
        C_p = _as_points("C_p", C_p)
        z = C_p[:, 2]
        front = z > self.near
        iz = np.where(front, 1.0 / np.where(front, z, 1.0), np.nan)
        uv = np.empty((C_p.shape[0], 2))
        uv[:, 0] = self.fx * C_p[:, 0] * iz + self.cx
        uv[:, 1] = self.fy * C_p[:, 1] * iz + self.cy
        with np.errstate(invalid="ignore"):
            inside = ((uv[:, 0] >= 0.0) & (uv[:, 0] < self.width)
                      & (uv[:, 1] >= 0.0) & (uv[:, 1] < self.height))
        return Projection(uv=uv, valid=front & inside)


@dataclass(frozen=True, eq=False)
class CameraRig:
    """A camera fixed to the head: ``H_R_C`` (3,3) rotation of the camera frame in the
    head frame, ``H_p_C`` (3,) [m] camera centre in the head frame.

    Default: the camera at the head centre (``H_p_C = 0``) looking forward, so with an
    upright head its optical axis is world +y, image x is world +x (right) and image
    y is world -z (down); see :data:`H_R_C_FORWARD`.
    """
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    H_R_C: np.ndarray = field(default_factory=lambda: H_R_C_FORWARD.copy())
    H_p_C: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        if not isinstance(self.camera, PinholeCamera):
            raise VisionConfigError("rig.camera", "must be a PinholeCamera", type(self.camera).__name__)
        try:
            R = as_rotation("rig.H_R_C", self.H_R_C)
            p = as_vector3("rig.H_p_C", self.H_p_C)
        except VisionInputError as e:
            raise VisionConfigError(e.field, str(e), e.value) from None
        object.__setattr__(self, "H_R_C", _readonly(R))
        object.__setattr__(self, "H_p_C", _readonly(p))

    def camera_pose(self, *, W_R_H: np.ndarray, W_p_H: np.ndarray) -> CameraPose:
        """The camera pose in the world (:class:`CameraPose`) for the head pose
        ``W_R_H`` (3,3), ``W_p_H`` (3,) [m]."""
        return CameraPose(W_R_C=W_R_H @ self.H_R_C, W_p_C=W_p_H + W_R_H @ self.H_p_C)

    def world_to_camera(self, *, W_p, W_R_H: np.ndarray, W_p_H: np.ndarray) -> np.ndarray:
        """World points ``W_p`` (N,3) [m] expressed in the camera frame: ``C_p`` (N,3) [m]."""
        W_p = _as_points("W_p", W_p)
        W_R_C, W_p_C = self.camera_pose(W_R_H=np.asarray(W_R_H, float), W_p_H=np.asarray(W_p_H, float))
        return (W_p - W_p_C) @ W_R_C

    def project_world(self, *, W_p, W_R_H: np.ndarray, W_p_H: np.ndarray) -> Projection:
        """Project world points ``W_p`` (N,3) [m] seen from the head pose; see
        :meth:`PinholeCamera.project`."""
        return self.camera.project(C_p=self.world_to_camera(W_p=W_p, W_R_H=W_R_H, W_p_H=W_p_H))


@dataclass(frozen=True, eq=False)
class Target:
    """Static target: ``W_p`` (N,3) [m] model points in the world, indexed 0..N-1
    (the point ids a detector reports), and a ``name``."""
    W_p: np.ndarray
    name: str = "target"

    def __post_init__(self):
        try:
            P = _as_points("target.W_p", self.W_p)
        except VisionInputError as e:
            raise VisionConfigError(e.field, str(e), e.value) from None
        if P.shape[0] < 3:
            raise VisionConfigError("target.W_p", "needs at least 3 points", P.shape[0])
        object.__setattr__(self, "W_p", _readonly(P))

    @property
    def n_points(self) -> int:
        return int(self.W_p.shape[0])

    @classmethod
    def board(cls, *, W_p_centre=(0.0, 3.0, 1.6), W_R_B=None, width: float = 0.6,
              square: float | None = None, relief: float = 0.3, name: str = "board") -> "Target":
        """A square board of ``width`` [m] carrying a 2 x 2 grid of black squares; the
        model points are the 16 square corners.

        ``W_p_centre`` (3,) [m]: board centre in the world; default 3 m ahead of the
        walk's start at head height 1.6 m.  ``W_R_B`` (3,3): board orientation, its
        face in the board's x-z plane and its normal along board -y; the default
        (identity) makes it face the robot walking along +y.  ``square`` [m]: side of
        each square (default ``width / 3``), the squares centred at ``+-0.3 width``
        from the centre.  ``relief`` [m]: the upper-left and lower-right squares stand
        out of the board towards the viewer by this much (0: a planar target).

        The default relief of 0.3 m makes it a 3-D marker, as the estimator the paper
        cites observes a 3-D object: seen from 3 m with the default camera and 0.5 px
        noise, a planar 0.6 m board leaves the lateral shift / yaw and the vertical
        shift / pitch pairs nearly unobservable (sigma ~0.15 m and ~3 deg; the error is
        then far from Gaussian, the normalised error squared averages ~12.6 instead of
        6 and Gauss-Newton creeps), while the 0.3 m relief gives sigma ~17 mm
        lateral and vertical, ~9 mm forward, ~0.35 deg, and ~4 solver iterations.

        A robot walking along +y sees the board until it gets within ~0.5 m of it
        (default camera) or walks past it: then the target is out of view and the
        estimate is lost.
        """
        W_p_centre = as_vector3("board.W_p_centre", W_p_centre)
        W_R_B = np.eye(3) if W_R_B is None else as_rotation("board.W_R_B", W_R_B)
        if not (np.isfinite(width) and width > 0.0):
            raise VisionConfigError("board.width", "must be > 0 [m]", width)
        s = width / 3.0 if square is None else float(square)
        c = 0.3 * width
        if not (np.isfinite(s) and 0.0 < s and c + 0.5 * s <= 0.5 * width + 1e-12):
            raise VisionConfigError("board.square", f"must be in (0, {0.4 * width:.4g}] [m] to fit the board", square)
        if not np.isfinite(relief):
            raise VisionConfigError("board.relief", "must be finite [m]", relief)
        pts = []
        for k, (sx, sz) in enumerate(((-1, 1), (1, 1), (-1, -1), (1, -1))):
            dy = -relief if k in (0, 3) else 0.0
            for ex, ez in ((-1, 1), (1, 1), (1, -1), (-1, -1)):
                pts.append((sx * c + ex * 0.5 * s, dy, sz * c + ez * 0.5 * s))
        B_p = np.array(pts)
        return cls(W_p=W_p_centre + B_p @ W_R_B.T, name=name)


def default_target() -> Target:
    """The default 16-point 3-D board: 0.6 m wide, 3 m ahead, centre 1.6 m high, two of
    its four squares 0.3 m proud of it (see :meth:`Target.board`)."""
    return Target.board()


@dataclass(frozen=True, eq=False)
class Frame:
    """One simulated image: ``uv`` (M,2) [px] observed pixels of the visible model
    points, ``point_ids`` (M,) int64 their indices in the target, and the
    ``pixel_noise_px`` [px] standard deviation they were rendered with."""
    uv: np.ndarray
    point_ids: np.ndarray
    pixel_noise_px: float

    @property
    def n_points(self) -> int:
        return int(self.point_ids.shape[0])


def simulate_frame(*, W_R_H, W_p_H, rng: np.random.Generator, pixel_noise_px: float,
                   rig: CameraRig | None = None, target: Target | None = None) -> Frame:
    """Render the target as seen by the head camera at head pose ``W_R_H`` (3,3),
    ``W_p_H`` (3,) [m].

    A point is visible when its true projection is in front of the camera and inside
    the image; its observed pixel is the true one plus iid N(0, ``pixel_noise_px``^2)
    noise on u and v, drawn from ``rng``.  ``rig`` and ``target`` default to
    :class:`CameraRig()` and :func:`default_target`.  Returns :class:`Frame`.
    """
    rig = CameraRig() if rig is None else rig
    target = default_target() if target is None else target
    W_R_H = as_rotation("W_R_H", W_R_H)
    W_p_H = as_vector3("W_p_H", W_p_H)
    if not (np.isfinite(pixel_noise_px) and pixel_noise_px >= 0.0):
        raise VisionInputError("pixel_noise_px", "must be >= 0 [px]", pixel_noise_px)
    uv, valid = rig.project_world(W_p=target.W_p, W_R_H=W_R_H, W_p_H=W_p_H)
    ids = np.flatnonzero(valid).astype(np.int64)
    uv = uv[ids]
    if pixel_noise_px > 0.0:
        uv = uv + rng.normal(scale=pixel_noise_px, size=uv.shape)
    return Frame(uv=uv, point_ids=ids, pixel_noise_px=float(pixel_noise_px))
