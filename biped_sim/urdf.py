"""URDF of the humanoid, generated from the one zero-pose description of :mod:`biped_sim.body`.

Two flavours, same bodies, masses, inertias and axes:

* ``urdf_string(model)`` (``root=None``): rooted at the ``pelvis`` link, anatomical
  joints pelvis-outward (``left_hip``, ``left_knee``, ``left_ankle``, ``right_*``,
  ``waist``, ``trunk_pitch``, ``trunk_roll``, ``right_shoulder`` ... ``neck``), the
  convention of ``/joint_states``.  This is the ``robot_description`` for
  robot_state_publisher / RViz / Foxglove.  The pelvis frame sits at the pelvis
  centre (the hip height above the world origin in the zero pose).

* ``urdf_string(model, root='left_foot')`` (or ``'right_foot'``): the kinematic tree
  of :mod:`biped_sim.tree` exactly -- a ``world`` link (= world frame W), a prismatic
  joint ``slip`` along y (tree coordinate y1), a massless ``slider`` link, the revolute
  ``pivot`` about x at the support toe (or heel, ``pivot='heel'``) (q1), then the
  support foot, the support leg *reversed* and the rest of the body.  Every URDF
  joint angle equals the tree coordinate of the same index; the support-leg joints
  keep their anatomical names but, because they are traversed foot-to-pelvis, their
  angle is the *negative* of the anatomical one (``left_ankle`` of the left-rooted
  URDF = q2 = -anatomical left ankle).  :func:`tree_joint_order` gives the joint
  names in tree coordinate order.  Joint damping follows the tree (``d_i`` of link
  ``i``, the tree child of joint ``i``; ``k_f1`` for ``slip``).

Every link frame is parallel to W in the zero pose with its origin on its joint, so
all joint origins have ``rpy="0 0 0"``; inertial origins are the COMs and inertia
tensors are about the COM in link (= W) axes.  Numbers are written with ``repr`` so
they parse back to exactly the same floats.  Massless links (``world``,
``slider`` and the point frames) have no ``<inertial>`` element.  Point frames
(``head_top``, ``head_centre``, ``left_toe``, ``left_heel``, ``right_toe``,
``right_heel``) are links on fixed joints named ``<point>_fixed``.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np

from .tree import SIDES, Root

POINT_FRAMES = ("head_top", "head_centre", "left_toe", "left_heel", "right_toe", "right_heel")

REVOLUTE_LIMIT = math.pi          # [rad] generous: +-pi on every revolute joint
REVOLUTE_EFFORT = 1000.0          # [N m]
REVOLUTE_VELOCITY = 100.0         # [rad/s]
SLIP_LIMIT = 100.0                # [m]
SLIP_EFFORT = 10000.0             # [N]
SLIP_VELOCITY = 100.0             # [m/s]

_COLOURS = {
    "head": ("skin", "0.9 0.75 0.6 1"),
    "upper_body": ("torso", "0.2 0.4 0.8 1"),
    "middle_body": ("torso", "0.2 0.4 0.8 1"),
    "lower_body": ("torso", "0.2 0.4 0.8 1"),
    "waist": ("torso", "0.2 0.4 0.8 1"),
    "upper_arm": ("limb", "0.7 0.7 0.7 1"),
    "lower_arm": ("limb", "0.7 0.7 0.7 1"),
    "hand": ("skin", "0.9 0.75 0.6 1"),
    "upper_leg": ("limb", "0.7 0.7 0.7 1"),
    "lower_leg": ("limb", "0.7 0.7 0.7 1"),
    "foot": ("shoe", "0.15 0.15 0.15 1"),
}


def _f(x) -> str:
    return repr(float(x))


def _v(v) -> str:
    return " ".join(_f(x) for x in v)


def _parse_root(root, pivot: str) -> Root | None:
    if root is None:
        return None
    if isinstance(root, Root):
        return root
    for side in SIDES:
        if root in (f"{side}_foot", side):
            return Root(side=side, pivot=pivot)
    raise ValueError(f"root must be None, 'left_foot' or 'right_foot', got {root!r}")


def _geometry(model, body) -> tuple[str, str]:
    """(visual geometry element, rpy of the visual origin) for a body of the model card."""
    cfg = model.config
    L = cfg.links
    r = cfg.limb_radius
    if body.kind == "head":
        return f'<sphere radius="{_f(cfg.head_radius)}"/>', "0 0 0"
    if body.kind == "upper_body":
        return f'<box size="{_v(cfg.upper_body_box)}"/>', "0 0 0"
    if body.kind == "waist":      # horizontal, hip to hip: cylinder along x
        return (f'<cylinder radius="{_f(r)}" length="{_f(cfg.hip_width)}"/>',
                f"0 {_f(math.pi / 2)} 0")
    if body.kind == "foot":       # heel to toe: cylinder along y
        return (f'<cylinder radius="{_f(r)}" length="{_f(cfg.choice("foot_length"))}"/>',
                f"{_f(math.pi / 2)} 0 0")
    return f'<cylinder radius="{_f(r)}" length="{_f(L[body.kind].length)}"/>', "0 0 0"


def _link(model, name: str, body, B_com) -> list[str]:
    """A link with inertial (at the COM, about the COM) and visual geometry; ``body=None``: massless."""
    if body is None:
        return [f"  <link name={quoteattr(name)}/>"]
    I = np.asarray(body.inertia, dtype=float)
    geom, rpy = _geometry(model, body)
    mat = _COLOURS[body.kind][0]
    return [
        f"  <link name={quoteattr(name)}>",
        "    <inertial>",
        f'      <origin xyz="{_v(B_com)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(body.mass)}"/>',
        f'      <inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}"'
        f' iyy="{_f(I[1, 1])}" iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/>',
        "    </inertial>",
        "    <visual>",
        f'      <origin xyz="{_v(B_com)}" rpy="{rpy}"/>',
        f"      <geometry>{geom}</geometry>",
        f'      <material name="{mat}"/>',
        "    </visual>",
        "  </link>",
    ]


def _joint(name: str, jtype: str, parent: str, child: str, xyz, axis=None, damping=None,
           comment: str | None = None) -> list[str]:
    out = []
    if comment:
        out.append(f"  <!-- {comment} -->")
    out += [
        f"  <joint name={quoteattr(name)} type=\"{jtype}\">",
        f"    <parent link={quoteattr(parent)}/>",
        f"    <child link={quoteattr(child)}/>",
        f'    <origin xyz="{_v(xyz)}" rpy="0 0 0"/>',
    ]
    if jtype != "fixed":
        out.append(f'    <axis xyz="{_v(axis)}"/>')
        if jtype == "prismatic":
            lim, eff, vel = SLIP_LIMIT, SLIP_EFFORT, SLIP_VELOCITY
        else:
            lim, eff, vel = REVOLUTE_LIMIT, REVOLUTE_EFFORT, REVOLUTE_VELOCITY
        out.append(f'    <limit lower="{_f(-lim)}" upper="{_f(lim)}" effort="{_f(eff)}" velocity="{_f(vel)}"/>')
        out.append(f'    <dynamics damping="{_f(damping)}" friction="0.0"/>')
    out.append("  </joint>")
    return out


def _materials() -> list[str]:
    seen = {}
    for mat, rgba in _COLOURS.values():
        seen.setdefault(mat, rgba)
    return [f'  <material name="{m}"><color rgba="{c}"/></material>' for m, c in seen.items()]


def urdf_string(model, *, root=None, pivot: str = "toe") -> str:
    """URDF of ``model`` (a :class:`biped_sim.model.Model`) as a string.

    ``root=None``: rooted at the pelvis with anatomical joints (robot_description).
    ``root='left_foot'``/``'right_foot'`` (or a :class:`~biped_sim.tree.Root`): the
    support-foot-rooted tree of :mod:`biped_sim.tree`, pivoting at ``pivot``
    (``'toe'`` or ``'heel'``), URDF joint angles = tree coordinates.
    """
    r = _parse_root(root, pivot)
    body = model.body
    lines = ['<?xml version="1.0"?>']
    if r is None:
        lines.append('<robot name="vla_biped">')
        lines.append("  <!-- Generated by biped_sim.urdf from config/model.yaml; pelvis-rooted, "
                     "anatomical joints pelvis-outward (the /joint_states convention). -->")
        lines += _materials()
        origin = {"pelvis": np.array(body.bodies["pelvis"].W_com, dtype=float)}
        for j in body.joints:
            origin[j.child] = np.array(j.W_origin, dtype=float)
        for name in ("pelvis", *(j.child for j in body.joints)):
            b = body.bodies[name]
            lines += _link(model, name, b, np.array(b.W_com) - origin[name])
        for j in body.joints:
            lines += _joint(j.name, "revolute", j.parent, j.child, origin[j.child] - origin[j.parent],
                            j.axis, body.bodies[j.child].damping)
        for p in POINT_FRAMES:
            bname, W_pt = body.points[p]
            lines += _link(model, p, None, None)
            lines += _joint(f"{p}_fixed", "fixed", bname, p, np.array(W_pt) - origin[bname])
    else:
        tree = model.tree(r)
        s = r.side
        lines.append(f'<robot name="vla_biped_{s}_support">')
        lines.append(f"  <!-- Generated by biped_sim.urdf: the kinematic tree rooted at the {s} foot, "
                     f"pivot at its {r.pivot}. URDF joint angle = tree coordinate (y1, q1..q17). -->")
        lines += _materials()
        lines += _link(model, "world", None, None)
        for i, bname in enumerate(tree.body_names):
            b = body.bodies.get(bname) if i > 0 else None
            lines += _link(model, bname, b, tree.com[i])
        for i, (bname, jname) in enumerate(zip(tree.body_names, tree.joint_names)):
            par = tree.parent[i]
            parent = "world" if par < 0 else tree.body_names[par]
            xyz = tree.p_hat[i] + (tree.W_p_root0 if par < 0 else 0.0)
            jtype = "prismatic" if i == 0 else "revolute"
            comment = None
            if tree.sign[i] < 0:
                comment = (f"{jname}: support leg traversed foot-to-pelvis; this angle is the "
                           f"NEGATIVE of the anatomical {jname} angle (tree q{i})")
            elif i == 0:
                comment = "slip: tree coordinate y1, prismatic along W y"
            elif i == 1:
                comment = f"pivot: tree coordinate q1, about x at the {s} {r.pivot}"
            lines += _joint(jname, jtype, parent, bname, xyz, tree.axis[i], tree.damping[i], comment)
        for p in POINT_FRAMES:
            i, off = tree.point(p)
            lines += _link(model, p, None, None)
            lines += _joint(f"{p}_fixed", "fixed", tree.body_names[i], p, off)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def tree_joint_order(model, root, *, pivot: str = "toe") -> tuple[str, ...]:
    """URDF joint names of the ``root``-rooted URDF in tree coordinate order (y1, q1, ..., q17)."""
    r = _parse_root(root, pivot)
    if r is None:
        raise ValueError("tree_joint_order needs a foot root ('left_foot' or 'right_foot'); "
                         "the pelvis-rooted URDF has no tree coordinates")
    return tuple(model.tree(r).joint_names)
