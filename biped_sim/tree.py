"""The kinematic tree of the paper (Fig. 1), rooted at the supporting foot.

Coordinates (Eq. 15): ``q = [y1, q1, q2, ..., q17]``, index 0 is ``y1``, index ``i``
is ``q_i``; body ``i`` is the paper's link ``i`` (body 0 is the massless slider of
the support-foot contact).  ``n = 18``.

======  ==========================  =================================
index   joint                       parent -> child
======  ==========================  =================================
0       y1 slip, prismatic along y   ground -> contact point
1       q1 contact pivot, about x    contact point -> support foot
2,3,4   support ankle, knee, hip     foot -> lower leg -> upper leg -> waist
5,6,7   free hip, knee, ankle        waist -> upper leg -> lower leg -> foot
8       waist (q8), twist or roll    waist -> lower body
9, 10   trunk pitch (x), roll (y)    lower -> middle -> upper body
11-13   right shoulder, elbow, wrist upper body -> right arm
14-16   left shoulder, elbow, wrist  upper body -> left arm
17      neck                         upper body -> head
======  ==========================  =================================

Frame convention (used in every variable name of the package): a prefix names the
frame a vector is expressed in: ``W_`` world, ``S_`` world-parallel axes at the
support-foot contact point, ``i_``/``B_`` the body's own frame.  Body ``i``'s frame
has its origin on joint ``i`` and is parallel to W when every coordinate is zero.

The support leg is traversed against its anatomical direction, so its tree angles are
the negatives of the anatomical ones: ``q2 = -ankle``, ``q3 = -knee``, ``q4 = -hip``
of the support side.  All other tree angles equal the anatomical angles.  The ground
frame of the tree sits at ``W_p_root`` (the world position of the contact point
when ``y1 = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import BodyModel
from .errors import ModelError

N_COORD = 18
REVOLUTE, PRISMATIC = 0, 1
SIDES = ("left", "right")
PIVOTS = ("toe", "heel")
COORD_NAMES = ("y1",) + tuple(f"q{i}" for i in range(1, 18))
# Joints the Visual Lifting Jacobian J_h spans (Eq. 17): q1..q4, q8, q9, q10, q17.
HEAD_CHAIN = (1, 2, 3, 4, 8, 9, 10, 17)
PARENT = (-1, 0, 1, 2, 3, 4, 5, 6, 4, 8, 9, 10, 11, 12, 10, 14, 15, 10)


def other(side: str) -> str:
    return "right" if side == "left" else "left"


@dataclass(frozen=True)
class Root:
    """Which foot supports the tree and which of its sole points is the pivot of q1."""
    side: str = "left"
    pivot: str = "toe"

    def __post_init__(self):
        if self.side not in SIDES:
            raise ModelError(f"support side must be one of {SIDES}, got {self.side!r}")
        if self.pivot not in PIVOTS:
            raise ModelError(f"pivot must be one of {PIVOTS}, got {self.pivot!r}")


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """Flat arrays of the tree rooted at ``root`` (read-only numpy arrays).

    parent (n,) int, -1 for ground; jtype (n,) REVOLUTE/PRISMATIC; axis (n,3) unit
    joint axis in the parent (= child) frame; p_hat (n,3) [m] joint origin in the
    parent frame at q = 0; mass (n,) [kg]; com (n,3) [m] centre of mass in the body
    frame; inertia (n,3,3) [kg m^2] about the COM, body axes; damping (n,) d_i
    [N m s/rad] (k_f1 [N s/m] for y1); sign (n,) +1/-1 tree angle = sign *
    anatomical angle; body_names/joint_names (n,) anatomical names; points: name ->
    (body index, offset in the body frame [m]); W_p_root0 (3,) [m] the contact point
    in the zero pose.
    """
    root: Root
    parent: np.ndarray
    jtype: np.ndarray
    axis: np.ndarray
    p_hat: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    damping: np.ndarray
    sign: np.ndarray
    body_names: tuple
    joint_names: tuple
    points: dict
    W_p_root0: np.ndarray
    gravity: float

    @property
    def n(self) -> int:
        return int(self.parent.shape[0])

    def point(self, name: str) -> tuple[int, np.ndarray]:
        try:
            return self.points[name]
        except KeyError:
            raise ModelError(f"unknown point {name!r}; known: {sorted(self.points)}") from None

    def children(self, i: int) -> list[int]:
        return [j for j in range(self.n) if self.parent[j] == i]


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _ro_int(a) -> np.ndarray:
    a = np.array(a, dtype=np.int64)
    a.setflags(write=False)
    return a


def build_tree(body: BodyModel, root: Root, *, kf1: float = 0.0) -> KinematicTree:
    """Root the zero-pose body at ``root.side``'s foot, pivoting at ``root.pivot``."""
    s, f = root.side, other(root.side)
    # body index -> (anatomical body, anatomical joint of this tree joint, sign)
    layout = [
        ("slider", "slip", 1.0),
        (f"{s}_foot", "pivot", 1.0),
        (f"{s}_shank", f"{s}_ankle", -1.0),
        (f"{s}_thigh", f"{s}_knee", -1.0),
        ("pelvis", f"{s}_hip", -1.0),
        (f"{f}_thigh", f"{f}_hip", 1.0),
        (f"{f}_shank", f"{f}_knee", 1.0),
        (f"{f}_foot", f"{f}_ankle", 1.0),
        ("lower_body", "waist", 1.0),
        ("middle_body", "trunk_pitch", 1.0),
        ("upper_body", "trunk_roll", 1.0),
        ("right_upper_arm", "right_shoulder", 1.0),
        ("right_lower_arm", "right_elbow", 1.0),
        ("right_hand", "right_wrist", 1.0),
        ("left_upper_arm", "left_shoulder", 1.0),
        ("left_lower_arm", "left_elbow", 1.0),
        ("left_hand", "left_wrist", 1.0),
        ("head", "neck", 1.0),
    ]
    _, W_pivot = body.points[f"{s}_{root.pivot}"]
    W_pivot = np.array(W_pivot)
    origin = np.zeros((N_COORD, 3))
    axis = np.zeros((N_COORD, 3))
    jtype = np.zeros(N_COORD, dtype=np.int64)
    mass = np.zeros(N_COORD)
    com = np.zeros((N_COORD, 3))
    inertia = np.zeros((N_COORD, 3, 3))
    damping = np.zeros(N_COORD)
    sign = np.ones(N_COORD)
    for i, (bname, jname, sg) in enumerate(layout):
        sign[i] = sg
        if i == 0:
            origin[i], axis[i], jtype[i], damping[i] = W_pivot, (0.0, 1.0, 0.0), PRISMATIC, kf1
            continue
        if i == 1:
            origin[i], axis[i] = W_pivot, (1.0, 0.0, 0.0)
            damping[i] = body.bodies[bname].damping  # d_1: the foot's row of Table I
        else:
            j = body.joint(jname)
            origin[i], axis[i] = j.W_origin, j.axis
            # d_i acts at joint i, the joint whose child (in this tree) is link i.
            damping[i] = body.bodies[bname].damping
        b = body.bodies[bname]
        mass[i] = b.mass
        com[i] = np.array(b.W_com) - origin[i]
        inertia[i] = np.array(b.inertia)
    p_hat = np.zeros((N_COORD, 3))
    for i in range(N_COORD):
        p = PARENT[i]
        p_hat[i] = origin[i] - (W_pivot if p < 0 else origin[p])
    index_of = {bname: i for i, (bname, _, _) in enumerate(layout)}
    points = {}
    for pname, (bname, W_pt) in body.points.items():
        i = index_of[bname]
        side_free = pname.replace(f"{f}_", "free_") if pname.startswith(f) else None
        side_sup = pname.replace(f"{s}_", "support_") if pname.startswith(s) else None
        off = _ro(np.array(W_pt) - origin[i])
        points[pname] = (i, off)
        for alias in (side_free, side_sup):
            if alias:
                points[alias] = (i, off)
    return KinematicTree(
        root=root, parent=_ro_int(PARENT), jtype=_ro_int(jtype), axis=_ro(axis),
        p_hat=_ro(p_hat), mass=_ro(mass), com=_ro(com), inertia=_ro(inertia),
        damping=_ro(damping), sign=_ro(sign),
        body_names=tuple(b for b, _, _ in layout), joint_names=tuple(j for _, j, _ in layout),
        points=points, W_p_root0=_ro(W_pivot), gravity=body.gravity,
    )
