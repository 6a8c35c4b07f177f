"""Model-based visual head-pose estimation (the estimator the paper cites as [13]).

The paper (section III.1, Eq. 16) assumes the head pose psi(t) "is given directly".
This module replaces that assumption by the measurement a real robot would have: the
head camera of :mod:`biped_vision.camera` sees the known model points of a static
target, and :func:`estimate_pose` finds the 6-DoF head pose that minimises the
reprojection error, by Levenberg-Marquardt (Gauss-Newton with a safeguard) warm-started
from the previous pose.

Parametrisation: a pose increment ``xi = [dp (3), dtheta (3)]`` acts as
``W_p_H <- W_p_H + dp`` and ``W_R_H <- Exp(dtheta) W_R_H``, both in the world frame;
the covariance of a :class:`PoseEstimate` is in that order and those frames:
position x, y, z [m] then rotation vector x, y, z [rad], world frame.  The matching
error of an estimate against the truth is :func:`pose_error`.

:class:`HeadPoseEstimator` adds the timing of a real camera: frames captured at
multiples of 1 / frame_rate, each available ``latency`` later, stamped with its
capture time.  All times are integer nanoseconds.

The solver is a compiled (numba) kernel: ~20 us per estimate for 16 points at
0.5 px noise (4-5 iterations), most of it argument checking in Python (see
:func:`time_estimate_us`).  Its steps use a target-centred parametrisation (rotation
about the centroid of the model points), which is what a pose relative to a small
distant target is nearly linear in; results are reported in the head
parametrisation above.
"""

from __future__ import annotations

import math
import numbers
import time
from collections import deque
from dataclasses import dataclass, replace
from fractions import Fraction

import numba as nb
import numpy as np

from .camera import CameraRig, Target, as_rotation, as_vector3, default_target, simulate_frame
from .errors import FrameTimingError, VisionConfigError, VisionInputError

_JIT = dict(cache=True, fastmath=False, nogil=True, error_model="numpy")

# Kernel status codes.
_CONVERGED, _MAX_ITER, _BEHIND, _SINGULAR, _STALLED = 0, 1, 2, 3, 4

#: Default minimum number of visible points for an estimate.  Four non-collinear
#: points determine the pose, but with four the solution has no redundancy (a gross
#: error cannot show in the residual) and planar ambiguities are likelier; six is safer.
MIN_POINTS = 6


# --------------------------------------------------------------------------- rotations

def so3_exp(*, w) -> np.ndarray:
    """Rotation matrix (3,3) of the rotation vector ``w`` (3,) [rad] (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    th = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / (th * th)) * (K @ K)


def so3_log(*, R) -> np.ndarray:
    """Rotation vector (3,) [rad], angle in [0, pi], of the rotation matrix ``R`` (3,3)."""
    R = np.asarray(R, dtype=np.float64)
    c = min(1.0, max(-1.0, 0.5 * (np.trace(R) - 1.0)))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v * (1.0 + th * th / 6.0)
    if math.pi - th > 1e-6:
        return (th / (2.0 * math.sin(th))) * v
    # Near pi: R = 2 a a^T - I + O(pi - th); take the largest column of R + I.
    B = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    a /= np.linalg.norm(a)
    if a @ v < 0.0:
        a = -a
    return th * a


def pose_error(*, W_R_H, W_p_H, W_R_H_ref, W_p_H_ref) -> np.ndarray:
    """Error (6,) of the pose (``W_R_H``, ``W_p_H``) against a reference, in the
    covariance order of :class:`PoseEstimate`: ``W_p_H - W_p_H_ref`` [m] then
    ``Log(W_R_H W_R_H_ref^T)`` [rad] (rotation vector in the world frame)."""
    e = np.empty(6)
    e[:3] = np.asarray(W_p_H, float) - np.asarray(W_p_H_ref, float)
    e[3:] = so3_log(R=np.asarray(W_R_H, float) @ np.asarray(W_R_H_ref, float).T)
    return e


@dataclass(frozen=True, eq=False)
class HeadPose:
    """A head pose: ``W_R_H`` (3,3), ``W_p_H`` (3,) [m].  Unpacks as ``W_R_H, W_p_H``."""
    W_R_H: np.ndarray
    W_p_H: np.ndarray

    def __iter__(self):
        return iter((self.W_R_H, self.W_p_H))


def interpolate_pose(*, s: float, W_R_H0, W_p_H0, W_R_H1, W_p_H1) -> HeadPose:
    """Pose at fraction ``s`` in [0, 1] between pose 0 and pose 1: position linear,
    rotation along the geodesic (``W_R_H0 Exp(s Log(W_R_H0^T W_R_H1))``)."""
    W_R_H0 = np.asarray(W_R_H0, float)
    W_R_H1 = np.asarray(W_R_H1, float)
    W_p_H0 = np.asarray(W_p_H0, float)
    W_p_H1 = np.asarray(W_p_H1, float)
    R = W_R_H0 @ so3_exp(w=s * so3_log(R=W_R_H0.T @ W_R_H1))
    return HeadPose(W_R_H=R, W_p_H=W_p_H0 + s * (W_p_H1 - W_p_H0))


# --------------------------------------------------------------------------- kernel

@nb.njit(**_JIT)
def _exp_left(w, R, out):
    """out = Exp(w) @ R."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < 1e-8:
        a = 1.0
        b = 0.5
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    K = np.empty((3, 3))
    K[0, 0] = 0.0
    K[0, 1] = -w[2]
    K[0, 2] = w[1]
    K[1, 0] = w[2]
    K[1, 1] = 0.0
    K[1, 2] = -w[0]
    K[2, 0] = -w[1]
    K[2, 1] = w[0]
    K[2, 2] = 0.0
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for m in range(3):
                kk += K[i, m] * K[m, j]
            E[i, j] = (1.0 if i == j else 0.0) + a * K[i, j] + b * kk
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]


@nb.njit(**_JIT)
def _residuals(W_p, uv, fx, fy, cx, cy, near, H_R_C, H_p_C, R, p, r, J):
    """Residuals r (2M,) = predicted - observed [px] and Jacobian J (2M,6) d r / d xi at
    the head pose (R, p).  Returns the cost sum r^2 [px^2], or -1 if a point is not in
    front of the camera."""
    # A = W_R_C^T (rows: camera axes in world), c = camera centre offset from the head.
    A = np.empty((3, 3))
    for k in range(3):
        for j in range(3):
            A[k, j] = R[j, 0] * H_R_C[0, k] + R[j, 1] * H_R_C[1, k] + R[j, 2] * H_R_C[2, k]
    c0 = R[0, 0] * H_p_C[0] + R[0, 1] * H_p_C[1] + R[0, 2] * H_p_C[2]
    c1 = R[1, 0] * H_p_C[0] + R[1, 1] * H_p_C[1] + R[1, 2] * H_p_C[2]
    c2 = R[2, 0] * H_p_C[0] + R[2, 1] * H_p_C[1] + R[2, 2] * H_p_C[2]
    cost = 0.0
    dP = np.empty((3, 3))  # d C_p / d dp     = -A
    dT = np.empty((3, 3))  # d C_p / d dtheta = rows a_k x d
    for i in range(W_p.shape[0]):
        d0 = W_p[i, 0] - p[0]
        d1 = W_p[i, 1] - p[1]
        d2 = W_p[i, 2] - p[2]
        e0 = d0 - c0
        e1 = d1 - c1
        e2 = d2 - c2
        X = A[0, 0] * e0 + A[0, 1] * e1 + A[0, 2] * e2
        Y = A[1, 0] * e0 + A[1, 1] * e1 + A[1, 2] * e2
        Z = A[2, 0] * e0 + A[2, 1] * e1 + A[2, 2] * e2
        if not Z > near:
            return -1.0
        iz = 1.0 / Z
        ru = fx * X * iz + cx - uv[i, 0]
        rv = fy * Y * iz + cy - uv[i, 1]
        r[2 * i] = ru
        r[2 * i + 1] = rv
        cost += ru * ru + rv * rv
        for k in range(3):
            dP[k, 0] = -A[k, 0]
            dP[k, 1] = -A[k, 1]
            dP[k, 2] = -A[k, 2]
            dT[k, 0] = A[k, 1] * d2 - A[k, 2] * d1
            dT[k, 1] = A[k, 2] * d0 - A[k, 0] * d2
            dT[k, 2] = A[k, 0] * d1 - A[k, 1] * d0
        xz = X * iz
        yz = Y * iz
        for j in range(3):
            J[2 * i, j] = fx * iz * (dP[0, j] - xz * dP[2, j])
            J[2 * i, 3 + j] = fx * iz * (dT[0, j] - xz * dT[2, j])
            J[2 * i + 1, j] = fy * iz * (dP[1, j] - yz * dP[2, j])
            J[2 * i + 1, 3 + j] = fy * iz * (dT[1, j] - yz * dT[2, j])
    return cost


@nb.njit(**_JIT)
def _normal_equations(J, r, H, g):
    n = J.shape[0]
    for a in range(6):
        s = 0.0
        for i in range(n):
            s += J[i, a] * r[i]
        g[a] = s
        for b in range(a, 6):
            s = 0.0
            for i in range(n):
                s += J[i, a] * J[i, b]
            H[a, b] = s
            H[b, a] = s


@nb.njit(**_JIT)
def _cholesky(A, L):
    """L L^T = A (6x6); False if A is not numerically positive definite."""
    scale = 0.0
    for k in range(6):
        scale = max(scale, A[k, k])
    if not scale > 0.0:
        return False
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 1e-13 * scale:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
        for i in range(j):
            L[i, j] = 0.0
    return True


@nb.njit(**_JIT)
def _chol_solve(L, b, x):
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@nb.njit(**_JIT)
def _solve_pose(W_p, uv, fx, fy, cx, cy, near, H_R_C, H_p_C, R0, p0, max_iter, step_tol,
                R_out, p_out, Hinv_out):
    """Levenberg-Marquardt on the reprojection error.  Writes the pose and (J^T J)^-1 at
    it; returns (status, iterations, cost [px^2])."""
    M = W_p.shape[0]
    r = np.empty(2 * M)
    J = np.empty((2 * M, 6))
    r_t = np.empty(2 * M)
    J_t = np.empty((2 * M, 6))
    H = np.empty((6, 6))
    Hd = np.empty((6, 6))
    L = np.zeros((6, 6))
    g = np.empty(6)
    dx = np.empty(6)
    R = R0.copy()
    p = p0.copy()
    R_t = np.empty((3, 3))
    p_t = np.empty(3)
    R_out[:, :] = R0
    p_out[:] = p0
    cost = _residuals(W_p, uv, fx, fy, cx, cy, near, H_R_C, H_p_C, R, p, r, J)
    if cost < 0.0:
        return _BEHIND, 0, math.inf
    # The solver steps in a target-centred parametrisation: xi_c = [dp', dtheta] moves the
    # head to (Exp(dtheta) R, o + Exp(dtheta)(p - o) + dp'), a rotation about the centroid o
    # of the model points.  Seen from the camera that is the target turning about its own
    # centre, which makes the weak "orbit" mode of a small distant target (lateral shift
    # against yaw) nearly linear, so Gauss-Newton converges in a few steps instead of
    # creeping along a curved valley.  J_c = J T with T = [[I, -[p - o]x], [0, I]].
    o = np.zeros(3)
    for i in range(M):
        for a in range(3):
            o[a] += W_p[i, a]
    for a in range(3):
        o[a] /= M
    Jc = np.empty((2 * M, 6))
    q = np.empty(3)
    qr = np.empty(3)
    lam = 1e-9
    status = _MAX_ITER
    it = 0
    while it < max_iter:
        it += 1
        for a in range(3):
            q[a] = p[a] - o[a]
        for i in range(2 * M):
            Jc[i, 0] = J[i, 0]
            Jc[i, 1] = J[i, 1]
            Jc[i, 2] = J[i, 2]
            # row J_pos (-[q]x): (-[q]x)_{:,0} = (0, -q2, q1), _{:,1} = (q2, 0, -q0), _{:,2} = (-q1, q0, 0)
            Jc[i, 3] = J[i, 3] - J[i, 1] * q[2] + J[i, 2] * q[1]
            Jc[i, 4] = J[i, 4] + J[i, 0] * q[2] - J[i, 2] * q[0]
            Jc[i, 5] = J[i, 5] - J[i, 0] * q[1] + J[i, 1] * q[0]
        _normal_equations(Jc, r, H, g)
        for a in range(6):
            for b in range(6):
                Hd[a, b] = H[a, b]
            Hd[a, a] = H[a, a] * (1.0 + lam)
            g[a] = -g[a]
        if not _cholesky(Hd, L):
            status = _SINGULAR
            break
        _chol_solve(L, g, dx)
        step = 0.0
        pred = 0.0  # reduction of the cost the linear model predicts [px^2]
        for a in range(6):
            step = max(step, abs(dx[a]))
            pred += dx[a] * g[a]
        if not step < 1e300:
            status = _SINGULAR
            break
        # Converged when the step is below tolerance, or too small to change the cost
        # beyond rounding (pixel-scale: at 1e-12 of the cost, a step of ~1e-6 of the
        # noise); the step is taken either way when it keeps the points in view.
        done = step < step_tol or pred <= 1e-12 * cost + 1e-24
        _exp_left(dx[3:], R, R_t)
        # p_t = o + Exp(dtheta) (p - o) + dp' (Exp(dtheta) = R_t R^T).
        for b in range(3):
            qr[b] = R[0, b] * q[0] + R[1, b] * q[1] + R[2, b] * q[2]
        for a in range(3):
            p_t[a] = o[a] + R_t[a, 0] * qr[0] + R_t[a, 1] * qr[1] + R_t[a, 2] * qr[2] + dx[a]
        cost_t = _residuals(W_p, uv, fx, fy, cx, cy, near, H_R_C, H_p_C, R_t, p_t, r_t, J_t)
        if cost_t >= 0.0 and (cost_t <= cost or done):
            R, R_t = R_t, R
            p, p_t = p_t, p
            r, r_t = r_t, r
            J, J_t = J_t, J
            cost = cost_t
            lam = max(0.1 * lam, 1e-12)
            if done:
                status = _CONVERGED
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                status = _STALLED
                break
    R_out[:, :] = R
    p_out[:] = p
    # Covariance factor at the final pose.
    _normal_equations(J, r, H, g)
    if not _cholesky(H, L):
        return _SINGULAR, it, cost
    e = np.zeros(6)
    col = np.empty(6)
    for j in range(6):
        e[:] = 0.0
        e[j] = 1.0
        _chol_solve(L, e, col)
        for i in range(6):
            Hinv_out[i, j] = col[i]
    return status, it, cost


@nb.njit(**_JIT)
def _gather(W_all, ids, uv, out):
    """out[i] = W_all[ids[i]]; returns -1, or the first i with ids[i] out of range, or -2
    when uv has a non-finite entry."""
    n = W_all.shape[0]
    for i in range(ids.shape[0]):
        k = ids[i]
        if k < 0 or k >= n:
            return i
        out[i, 0] = W_all[k, 0]
        out[i, 1] = W_all[k, 1]
        out[i, 2] = W_all[k, 2]
        if not (math.isfinite(uv[i, 0]) and math.isfinite(uv[i, 1])):
            return -2
    return -1


# --------------------------------------------------------------------------- estimate

@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """A head-pose measurement.

    ``W_R_H`` (3,3) and ``W_p_H`` (3,) [m]: the estimated head pose in the world.
    ``covariance`` (6,6): ``sigma^2 (J^T J)^-1``, order [position x, y, z (world) [m],
    rotation vector x, y, z (world) [rad]], i.e. of :func:`pose_error` of the estimate.
    ``rms_px`` [px]: RMS of the 2M reprojection residual components at the estimate.
    ``iterations``: solver iterations; ``converged``: the step fell below tolerance;
    ``n_points``: model points used.  ``lost``: no valid measurement, with ``reason``;
    then the pose fields repeat the warm start (the last known pose) and the covariance
    is infinite on its diagonal.  ``t_ns``: the image (capture) time [ns] when the
    estimate comes from :class:`HeadPoseEstimator`, else None.
    """
    W_R_H: np.ndarray
    W_p_H: np.ndarray
    covariance: np.ndarray
    rms_px: float
    iterations: int
    converged: bool
    lost: bool
    reason: str = ""
    n_points: int = 0
    t_ns: int | None = None


def _frozen(a):
    a.setflags(write=False)
    return a


def _lost(W_R_H0, W_p_H0, reason, *, n_points, iterations=0, converged=False, rms=math.nan):
    cov = np.zeros((6, 6))
    np.fill_diagonal(cov, math.inf)
    return PoseEstimate(W_R_H=_frozen(np.array(W_R_H0, float)), W_p_H=_frozen(np.array(W_p_H0, float)),
                        covariance=_frozen(cov), rms_px=float(rms), iterations=int(iterations),
                        converged=bool(converged), lost=True, reason=reason, n_points=int(n_points))


def estimate_pose(*, uv, point_ids, target: Target, rig: CameraRig, W_R_H0, W_p_H0,
                  pixel_noise_px: float, max_iter: int = 20, min_points: int = MIN_POINTS,
                  step_tol: float = 1e-10, residual_gate_px: float | None = None) -> PoseEstimate:
    """Head pose from one image of a known target, by Levenberg-Marquardt on the
    reprojection error, warm-started from (``W_R_H0`` (3,3), ``W_p_H0`` (3,) [m]).

    ``uv`` (M,2) [px]: observed pixels of the target's model points ``point_ids`` (M,)
    (indices into ``target.W_p``).  ``pixel_noise_px`` [px]: standard deviation sigma
    of the pixel noise, which scales the covariance ``sigma^2 (J^T J)^-1``.
    ``max_iter``: iteration limit; ``step_tol``: convergence when the largest step
    component (m, rad) falls below it.  ``min_points``: fewer visible points -> lost.
    ``residual_gate_px`` [px]: an RMS residual above it means a wrong minimum or a bad
    image -> lost (default ``max(1, 5 sigma)``).

    The estimate is lost (see :class:`PoseEstimate`) when too few points are visible,
    the warm start puts a model point behind the camera, the geometry is degenerate,
    the solve does not converge within ``max_iter`` or stalls, or the residual fails
    the gate.  Bad inputs raise :class:`~biped_vision.errors.VisionInputError`.
    """
    uv = np.asarray(uv, dtype=np.float64)
    ids = np.asarray(point_ids)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise VisionInputError("uv", "must be an (M, 2) array of pixels", uv.shape)
    m = int(uv.shape[0])
    if ids.shape != (m,):
        raise VisionInputError("point_ids", f"must have shape ({m},) to match uv", ids.shape)
    if ids.dtype.kind not in "iu":
        if m or ids.dtype.kind not in "f":  # an empty float array (np.array([])) is fine
            raise VisionInputError("point_ids", "must be integers", ids.dtype.name)
    uv = np.require(uv, requirements=("C", "W"))  # one compiled signature: writeable arrays
    W_p = np.empty((m, 3))
    bad = _gather(target.W_p, np.ascontiguousarray(ids, dtype=np.int64), uv, W_p)
    if bad == -2:
        raise VisionInputError("uv", "has non-finite entries", int((~np.isfinite(uv)).sum()))
    if bad >= 0:
        raise VisionInputError("point_ids", f"must be in [0, {target.n_points})", int(ids[bad]))
    W_R_H0 = as_rotation("W_R_H0", W_R_H0)
    W_p_H0 = as_vector3("W_p_H0", W_p_H0)
    sigma = float(pixel_noise_px)
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise VisionInputError("pixel_noise_px", "must be >= 0 [px]", pixel_noise_px)
    if not (isinstance(max_iter, numbers.Integral) and max_iter >= 1):
        raise VisionInputError("max_iter", "must be an integer >= 1", max_iter)
    if not (isinstance(min_points, numbers.Integral) and min_points >= 3):
        raise VisionInputError("min_points", "must be an integer >= 3", min_points)
    gate = max(1.0, 5.0 * sigma) if residual_gate_px is None else float(residual_gate_px)

    if m < min_points:
        return _lost(W_R_H0, W_p_H0, f"too few points: {m} visible < min_points {min_points}",
                     n_points=m)
    cam = rig.camera
    R = np.empty((3, 3))
    p = np.empty(3)
    Hinv = np.empty((6, 6))
    status, it, cost = _solve_pose(W_p, uv,
                                   cam.fx, cam.fy, cam.cx, cam.cy, cam.near, rig.H_R_C, rig.H_p_C,
                                   np.require(W_R_H0, requirements=("C", "W")),
                                   np.require(W_p_H0, requirements=("C", "W")),
                                   int(max_iter), float(step_tol), R, p, Hinv)
    rms = math.sqrt(cost / (2 * m)) if math.isfinite(cost) else math.inf
    if status == _BEHIND:
        return _lost(W_R_H0, W_p_H0, "warm start puts model points behind the camera", n_points=m)
    if status == _SINGULAR:
        return _lost(W_R_H0, W_p_H0, f"degenerate geometry: J^T J singular with {m} points",
                     n_points=m, iterations=it, rms=rms)
    if status == _MAX_ITER:
        return _lost(W_R_H0, W_p_H0, f"did not converge in {it} iterations (rms {rms:.3g} px)",
                     n_points=m, iterations=it, rms=rms)
    if status == _STALLED:
        return _lost(W_R_H0, W_p_H0, f"solve stalled after {it} iterations (rms {rms:.3g} px)",
                     n_points=m, iterations=it, rms=rms)
    if not (rms <= gate):
        return _lost(W_R_H0, W_p_H0, f"residual {rms:.3g} px above the gate {gate:.3g} px "
                     "(wrong minimum or bad image)", n_points=m, iterations=it, converged=True, rms=rms)
    return PoseEstimate(W_R_H=_frozen(R), W_p_H=_frozen(p), covariance=_frozen(Hinv * (sigma * sigma)),
                        rms_px=rms, iterations=int(it), converged=True, lost=False, reason="",
                        n_points=m)


# --------------------------------------------------------------------------- timing

def _check_ns(t_ns) -> int:
    if isinstance(t_ns, bool) or not isinstance(t_ns, numbers.Integral):
        raise FrameTimingError("t_ns must be an integer number of nanoseconds", t_ns)
    return int(t_ns)


class HeadPoseEstimator:
    """The head camera and pose estimator running alongside the simulation.

    ``frame_rate_hz`` [Hz]: frame k is captured at the first integer nanosecond at or
    after k / frame_rate; it is available ``latency_s`` [s] (rounded to ns) after its
    capture.  :meth:`update` is called with the simulation time and the true head pose
    (at least once per frame period; every simulation step is best): it renders each
    frame captured since the previous call with the true pose interpolated to the
    capture instant (:func:`interpolate_pose`), estimates the pose warm-started from
    the previous good estimate, and returns the newest frame that has become
    available, stamped with its capture time: the frame captured at
    ``floor((t - latency) * rate) / rate``.  Frames that are superseded before they
    become available are dropped (never returned).

    ``pixel_noise_px`` [px], ``seed``: the pixel noise and its generator.
    ``W_R_H0``, ``W_p_H0``: warm start of the first frame; default: the true pose at
    that frame (an external detector initialises the tracker).  After a lost frame
    the next one is warm-started from the last good estimate.
    ``ideal``: bypass the camera: every :meth:`update` returns the true pose with zero
    covariance, stamped with the current time (the paper's "given directly").
    """

    def __init__(self, *, rig: CameraRig | None = None, target: Target | None = None,
                 frame_rate_hz: float = 100.0, latency_s: float = 0.02, pixel_noise_px: float = 0.5,
                 seed: int = 0, ideal: bool = False, min_points: int = MIN_POINTS, max_iter: int = 20,
                 W_R_H0=None, W_p_H0=None):
        self.rig = CameraRig() if rig is None else rig
        self.target = default_target() if target is None else target
        real = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
        if not (real(frame_rate_hz) and 0.0 < frame_rate_hz <= 1e6):
            raise VisionConfigError("estimator.frame_rate_hz", "must be in (0, 1e6] [Hz]", frame_rate_hz)
        if not (real(latency_s) and latency_s >= 0.0):
            raise VisionConfigError("estimator.latency_s", "must be >= 0 [s]", latency_s)
        if not (real(pixel_noise_px) and pixel_noise_px >= 0.0):
            raise VisionConfigError("estimator.pixel_noise_px", "must be >= 0 [px]", pixel_noise_px)
        if not (isinstance(min_points, numbers.Integral) and min_points >= 3):
            raise VisionConfigError("estimator.min_points", "must be an integer >= 3", min_points)
        if not (isinstance(max_iter, numbers.Integral) and max_iter >= 1):
            raise VisionConfigError("estimator.max_iter", "must be an integer >= 1", max_iter)
        if (W_R_H0 is None) != (W_p_H0 is None):
            raise VisionConfigError("estimator.W_R_H0", "give both W_R_H0 and W_p_H0 or neither",
                                    (W_R_H0 is None, W_p_H0 is None))
        self.frame_rate_hz = float(frame_rate_hz)
        self._rate = Fraction(self.frame_rate_hz).limit_denominator(1_000_000)
        self.latency_ns = int(round(latency_s * 1e9))
        self.pixel_noise_px = float(pixel_noise_px)
        self.ideal = bool(ideal)
        self.min_points = int(min_points)
        self.max_iter = int(max_iter)
        self._rng = np.random.default_rng(seed)
        self._warm = None if W_R_H0 is None else (as_rotation("W_R_H0", W_R_H0).copy(),
                                                  as_vector3("W_p_H0", W_p_H0).copy())
        self._prev = None            # (t_ns, W_R_H, W_p_H) of the previous update
        self._pending = deque()      # (frame index, PoseEstimate) captured, not yet available
        self.last: PoseEstimate | None = None

    # Frame clock, exact in integers: index k <-> capture time ceil(k 1e9 / rate) ns.
    def frame_index(self, *, t_ns: int) -> int:
        """Index of the last frame captured at or before ``t_ns`` [ns]."""
        return (int(t_ns) * self._rate.numerator) // (self._rate.denominator * 1_000_000_000)

    def capture_time_ns(self, *, k: int) -> int:
        """Capture time [ns] of frame ``k``."""
        return -((-int(k) * self._rate.denominator * 1_000_000_000) // self._rate.numerator)

    def _measure(self, W_R_H, W_p_H, t_c):
        frame = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=self._rng, pixel_noise_px=self.pixel_noise_px,
                               rig=self.rig, target=self.target)
        R0, p0 = self._warm if self._warm is not None else (W_R_H, W_p_H)
        est = estimate_pose(uv=frame.uv, point_ids=frame.point_ids, target=self.target, rig=self.rig,
                            W_R_H0=R0, W_p_H0=p0, pixel_noise_px=self.pixel_noise_px,
                            max_iter=self.max_iter, min_points=self.min_points)
        if not est.lost:
            self._warm = (est.W_R_H, est.W_p_H)
        return replace(est, t_ns=t_c)

    def update(self, *, t_ns: int, W_R_H_true, W_p_H_true) -> PoseEstimate | None:
        """Advance the camera to ``t_ns`` [ns] with the true head pose ``W_R_H_true``
        (3,3), ``W_p_H_true`` (3,) [m] at that time.

        Returns the newest measurement that became available since the previous call
        (a :class:`PoseEstimate` stamped with its image capture time ``t_ns``, possibly
        ``lost``), or None when no new frame is available.  In ``ideal`` mode: the true
        pose, zero covariance, stamped ``t_ns``.  Time must not go backwards.
        """
        t = _check_ns(t_ns)
        if self._prev is not None and t < self._prev[0]:
            raise FrameTimingError(f"time went backwards from {self._prev[0]} ns", t)
        R = as_rotation("W_R_H_true", W_R_H_true).copy()
        p = as_vector3("W_p_H_true", W_p_H_true).copy()
        if self.ideal:
            self._prev = (t, R, p)
            self.last = PoseEstimate(W_R_H=_frozen(R), W_p_H=_frozen(p), covariance=_frozen(np.zeros((6, 6))),
                                     rms_px=0.0, iterations=0, converged=True, lost=False, reason="",
                                     n_points=0, t_ns=t)
            return self.last
        k_now = self.frame_index(t_ns=t)
        k_avail = self.frame_index(t_ns=t - self.latency_ns)
        # Frames captured in (t_prev, t]; on the first call only one captured exactly at t.
        k_lo = self.frame_index(t_ns=(t - 1) if self._prev is None else self._prev[0]) + 1
        for k in range(max(k_lo, k_avail), k_now + 1):
            t_c = self.capture_time_ns(k=k)
            if t_c == t or self._prev is None:
                Rc, pc = R, p
            else:
                t0, R0, p0 = self._prev
                Rc, pc = interpolate_pose(s=(t_c - t0) / (t - t0), W_R_H0=R0, W_p_H0=p0, W_R_H1=R, W_p_H1=p)
            self._pending.append((k, self._measure(Rc, pc, t_c)))
        self._prev = (t, R, p)
        out = None
        while self._pending and self._pending[0][0] <= k_avail:
            out = self._pending.popleft()[1]
        if out is not None:
            self.last = out
        return out


# --------------------------------------------------------------------------- benchmark

def time_estimate_us(n: int = 2000, *, repeats: int = 3) -> float:
    """Microseconds per :func:`estimate_pose` call (best of ``repeats`` runs of ``n``):
    16 points of the default board seen from the walk's start (3 m), 0.5 px noise,
    warm start off by ~1 cm and ~0.5 deg (the motion between two frames at 100 Hz).
    The benchmark figure ``vision_estimate_us``."""
    rig, target = CameraRig(), default_target()
    rng = np.random.default_rng(0)
    W_R_H = np.eye(3)
    W_p_H = np.array([0.0, 0.0, 1.58])
    frames, starts = [], []
    for _ in range(n):
        f = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=rng, pixel_noise_px=0.5, rig=rig, target=target)
        frames.append(f)
        starts.append((so3_exp(w=rng.normal(scale=np.deg2rad(0.5) / math.sqrt(3), size=3)) @ W_R_H,
                       W_p_H + rng.normal(scale=0.01 / math.sqrt(3), size=3)))
    estimate_pose(uv=frames[0].uv, point_ids=frames[0].point_ids, target=target, rig=rig,
                  W_R_H0=starts[0][0], W_p_H0=starts[0][1], pixel_noise_px=0.5)  # compile / load
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for f, (R0, p0) in zip(frames, starts):
            estimate_pose(uv=f.uv, point_ids=f.point_ids, target=target, rig=rig,
                          W_R_H0=R0, W_p_H0=p0, pixel_noise_px=0.5)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best
