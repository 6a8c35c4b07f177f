"""Points and orientations from world frames, in plain Python, to the bit of the kernels.

``point_world`` and ``point_rows`` do the float operations of the compiled
``contact.point_world`` in the same order, plus the tree root's world position, for one
state (the nodes) or for every row of a recorded run (the bag replay), so a head or pelvis
point published, logged or rebuilt from a bag is the plant's to the bit.  The quaternion
helpers convert the frames' rotation matrices for the ROS messages.  Positions [m], world
frame; quaternions (x, y, z, w).
"""

from __future__ import annotations

import math

import numpy as np


def _coord(p, R0, R1, R2, o, W):
    """One coordinate of ``p + R @ o + W`` (floats, or arrays over states), summed in the
    compiled ``contact.point_world``'s order."""
    return (p + R0 * o[0] + R1 * o[1] + R2 * o[2]) + W


def point_world(WR, Wp, b: int, off, W_p_root) -> tuple:
    """World point (x, y, z) [m] of body ``b`` at ``off`` (body frame) for the world frames
    WR (n, 3, 3), Wp (n, 3) of a tree whose root is at ``W_p_root``."""
    o = (float(off[0]), float(off[1]), float(off[2]))
    R, p = WR[b], Wp[b]
    return tuple(_coord(float(p[r]), float(R[r, 0]), float(R[r, 1]), float(R[r, 2]), o, float(W_p_root[r]))
                 for r in range(3))


def point_rows(R: np.ndarray, p: np.ndarray, off, W: np.ndarray) -> np.ndarray:
    """World points (m, 3) [m] of ``off`` for the body frames R (m, 3, 3), p (m, 3) of m
    states whose tree roots are at W (m, 3)."""
    o = (float(off[0]), float(off[1]), float(off[2]))
    out = np.empty((R.shape[0], 3))
    for r in range(3):
        out[:, r] = _coord(p[:, r], R[:, r, 0], R[:, r, 1], R[:, r, 2], o, W[:, r])
    return out


def quat_from_matrix(R) -> tuple:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (
        (float(R[0][0]), float(R[0][1]), float(R[0][2])),
        (float(R[1][0]), float(R[1][1]), float(R[1][2])),
        (float(R[2][0]), float(R[2][1]), float(R[2][2])))
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return (x / n, y / n, z / n, w / n)


def matrix_from_quat(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quat_axis_angle(axis, angle: float) -> tuple:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` about the unit ``axis``."""
    h = 0.5 * float(angle)
    s = math.sin(h)
    return (float(axis[0]) * s, float(axis[1]) * s, float(axis[2]) * s, math.cos(h))
