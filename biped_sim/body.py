"""The physical humanoid, independent of which foot supports it.

The body is described once, in its zero pose (upright, every joint angle zero,
both soles flat on the floor, pelvis centre above the world origin), with every
link's frame parallel to the world frame W (x to the robot's right, y forward,
z up).  From this one description :mod:`biped_sim.tree` builds the kinematic tree
rooted at either supporting foot, so both roots share exactly the same masses,
inertias, centres of mass and axes.

Anatomical joints are defined pelvis-outward (the convention of the URDF and of
``/joint_states``): each joint turns its distal link relative to its proximal one,
positive by the right-hand rule about its axis.  About +x a positive hip angle
swings the thigh forward, a negative knee angle flexes the knee, a positive
ankle angle lifts the toe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ModelConfig

AXIS_X = (1.0, 0.0, 0.0)
AXIS_Y = (0.0, 1.0, 0.0)
AXIS_Z = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Body:
    """A rigid link in the zero pose.  ``W_com`` [m] in W; ``inertia`` [kg m^2] about the COM, W axes."""
    name: str
    kind: str          # Table I row
    mass: float
    W_com: tuple
    inertia: tuple     # 3x3 as nested tuples
    damping: float     # d_i of the joint whose child (pelvis-outward) this link is


@dataclass(frozen=True)
class Joint:
    """An anatomical joint (pelvis-outward).  ``W_origin`` [m] in the zero pose; ``axis`` unit, W axes."""
    name: str
    parent: str
    child: str
    W_origin: tuple
    axis: tuple


@dataclass(frozen=True)
class BodyModel:
    """Bodies, anatomical joints and named points of the humanoid in its zero pose."""
    bodies: dict
    joints: tuple          # pelvis-outward, parents before children
    points: dict           # name -> (body name, W position in the zero pose)
    gravity: float

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)


def _cylinder(m: float, length: float, r: float, along: int) -> np.ndarray:
    """Inertia of a uniform slender cylinder (model card: m l^2/12 across, m r^2/2 along)."""
    across = m * length ** 2 / 12.0
    diag = [across, across, across]
    diag[along] = m * r ** 2 / 2.0
    return np.diag(diag)


def _box(m: float, lx: float, ly: float, lz: float) -> np.ndarray:
    return np.diag([m * (ly ** 2 + lz ** 2) / 12.0, m * (lx ** 2 + lz ** 2) / 12.0,
                    m * (lx ** 2 + ly ** 2) / 12.0])


def _t(v) -> tuple:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        return tuple(float(x) for x in a)
    return tuple(tuple(float(x) for x in row) for row in a)


def build_body(cfg: ModelConfig) -> BodyModel:
    """The zero-pose humanoid of the model card, from a validated configuration.

    Heights add up to Table I's 1.70 m: ankle 0.07 + lower leg 0.40 + upper leg 0.38
    + lower body 0.10 + middle body 0.10 + upper body 0.41 + head 0.24.
    """
    L = cfg.links
    r = cfg.limb_radius
    foot_len = float(cfg.choice("foot_length"))
    ankle_off = float(cfg.choice("ankle_offset"))
    h_ankle = cfg.ankle_height
    z_knee = h_ankle + L["lower_leg"].length
    z_hip = z_knee + L["upper_leg"].length
    z_mid = z_hip + L["lower_body"].length
    z_up = z_mid + L["middle_body"].length
    z_neck = z_up + L["upper_body"].length
    z_top = z_neck + L["head"].length
    z_shoulder = z_neck
    z_elbow = z_shoulder - L["upper_arm"].length
    z_wrist = z_elbow - L["lower_arm"].length
    z_fingertip = z_wrist - L["hand"].length
    hx = cfg.hip_width / 2.0
    sx = cfg.shoulder_offset
    q8_axis = AXIS_Z if cfg.choice("q8_axis") == "twist" else AXIS_Y

    bodies = {}
    joints = []
    points = {}

    def add(name, kind, com, inertia):
        bodies[name] = Body(name=name, kind=kind, mass=L[kind].mass, W_com=_t(com),
                            inertia=_t(inertia), damping=L[kind].damping)

    add("pelvis", "waist", (0.0, 0.0, z_hip), _cylinder(L["waist"].mass, cfg.hip_width, r, 0))
    for side, sgn in (("left", -1.0), ("right", 1.0)):
        x = sgn * hx
        heel = np.array([x, -ankle_off, 0.0])
        toe = np.array([x, foot_len - ankle_off, 0.0])
        ankle = np.array([x, 0.0, h_ankle])
        add(f"{side}_thigh", "upper_leg", (x, 0.0, (z_hip + z_knee) / 2),
            _cylinder(L["upper_leg"].mass, L["upper_leg"].length, r, 2))
        add(f"{side}_shank", "lower_leg", (x, 0.0, (z_knee + h_ankle) / 2),
            _cylinder(L["lower_leg"].mass, L["lower_leg"].length, r, 2))
        # Foot COM between its toe pivot and its ankle (model card); a cylinder along y, heel to toe.
        add(f"{side}_foot", "foot", (toe + ankle) / 2, _cylinder(L["foot"].mass, foot_len, r, 1))
        joints += [
            Joint(f"{side}_hip", "pelvis", f"{side}_thigh", _t((x, 0.0, z_hip)), AXIS_X),
            Joint(f"{side}_knee", f"{side}_thigh", f"{side}_shank", _t((x, 0.0, z_knee)), AXIS_X),
            Joint(f"{side}_ankle", f"{side}_shank", f"{side}_foot", _t(ankle), AXIS_X),
        ]
        points[f"{side}_heel"] = (f"{side}_foot", _t(heel))
        points[f"{side}_toe"] = (f"{side}_foot", _t(toe))
        points[f"{side}_ankle"] = (f"{side}_foot", _t(ankle))

    add("lower_body", "lower_body", (0.0, 0.0, (z_hip + z_mid) / 2),
        _cylinder(L["lower_body"].mass, L["lower_body"].length, r, 2))
    add("middle_body", "middle_body", (0.0, 0.0, (z_mid + z_up) / 2),
        _cylinder(L["middle_body"].mass, L["middle_body"].length, r, 2))
    bx, by, bz = cfg.upper_body_box
    add("upper_body", "upper_body", (0.0, 0.0, (z_up + z_neck) / 2), _box(L["upper_body"].mass, bx, by, bz))
    m_head = L["head"].mass
    add("head", "head", (0.0, 0.0, z_neck + L["head"].length / 2),
        np.eye(3) * 0.4 * m_head * cfg.head_radius ** 2)
    joints += [
        Joint("waist", "pelvis", "lower_body", _t((0.0, 0.0, z_hip)), q8_axis),
        Joint("trunk_pitch", "lower_body", "middle_body", _t((0.0, 0.0, z_mid)), AXIS_X),
        Joint("trunk_roll", "middle_body", "upper_body", _t((0.0, 0.0, z_up)), AXIS_Y),
    ]
    # Arm order follows the link numbers: 11-13 right arm, 14-16 left arm.
    for side, sgn in (("right", 1.0), ("left", -1.0)):
        x = sgn * sx
        add(f"{side}_upper_arm", "upper_arm", (x, 0.0, (z_shoulder + z_elbow) / 2),
            _cylinder(L["upper_arm"].mass, L["upper_arm"].length, r, 2))
        add(f"{side}_lower_arm", "lower_arm", (x, 0.0, (z_elbow + z_wrist) / 2),
            _cylinder(L["lower_arm"].mass, L["lower_arm"].length, r, 2))
        add(f"{side}_hand", "hand", (x, 0.0, (z_wrist + z_fingertip) / 2),
            _cylinder(L["hand"].mass, L["hand"].length, r, 2))
        joints += [
            Joint(f"{side}_shoulder", "upper_body", f"{side}_upper_arm", _t((x, 0.0, z_shoulder)), AXIS_X),
            Joint(f"{side}_elbow", f"{side}_upper_arm", f"{side}_lower_arm", _t((x, 0.0, z_elbow)), AXIS_X),
            Joint(f"{side}_wrist", f"{side}_lower_arm", f"{side}_hand", _t((x, 0.0, z_wrist)), AXIS_X),
        ]
    joints.append(Joint("neck", "upper_body", "head", _t((0.0, 0.0, z_neck)), AXIS_X))
    points["head_top"] = ("head", _t((0.0, 0.0, z_top)))
    points["head_centre"] = ("head", _t((0.0, 0.0, z_neck + L["head"].length / 2)))
    return BodyModel(bodies=bodies, joints=tuple(joints), points=points, gravity=cfg.gravity)
