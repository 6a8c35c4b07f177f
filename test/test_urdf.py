"""The URDF generator: structure, names, masses and full-precision round trip to body.py / tree.py."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from biped_sim.model import load
from biped_sim.urdf import POINT_FRAMES, tree_joint_order, urdf_string

ANATOMICAL = (
    "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle",
    "waist", "trunk_pitch", "trunk_roll", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "neck",
)
BODIES = (
    "pelvis", "left_thigh", "left_shank", "left_foot", "right_thigh", "right_shank", "right_foot",
    "lower_body", "middle_body", "upper_body", "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_arm", "left_lower_arm", "left_hand", "head",
)
FOOT_ROOTS = ("left_foot", "right_foot")


@pytest.fixture(scope="module")
def model():
    return load()


def _parse(model, root, **kw):
    return ET.fromstring(urdf_string(model, root=root, **kw))


def _vec(s):
    return np.array([float(x) for x in s.split()])


def _movable(robot):
    return [j for j in robot.findall("joint") if j.get("type") != "fixed"]


def _world_origins(robot, root_link, root_origin):
    """World position of every link frame (frames are world-parallel at q = 0)."""
    origin = {root_link: np.asarray(root_origin, dtype=float)}
    joints = robot.findall("joint")
    while len(origin) < len(robot.findall("link")):
        n = len(origin)
        for j in joints:
            p, c = j.find("parent").get("link"), j.find("child").get("link")
            if p in origin and c not in origin:
                assert j.find("origin").get("rpy") == "0 0 0"
                origin[c] = origin[p] + _vec(j.find("origin").get("xyz"))
        assert len(origin) > n, "disconnected URDF"
    return origin


@pytest.mark.parametrize("root", (None,) + FOOT_ROOTS)
def test_parses_and_counts(model, root):
    robot = _parse(model, root)
    assert robot.tag == "robot"
    links = [l.get("name") for l in robot.findall("link")]
    joints = robot.findall("joint")
    assert len(set(links)) == len(links)
    assert len({j.get("name") for j in joints}) == len(joints)
    fixed = [j for j in joints if j.get("type") == "fixed"]
    assert len(fixed) == len(POINT_FRAMES)
    if root is None:
        assert len(links) == 17 + len(POINT_FRAMES)
        assert {j.get("type") for j in _movable(robot)} == {"revolute"}
        assert len(_movable(robot)) == 16
    else:
        assert len(links) == 2 + 17 + len(POINT_FRAMES)       # world, slider
        types = [j.get("type") for j in _movable(robot)]
        assert types == ["prismatic"] + ["revolute"] * 17
    # exactly one root link, every other link the child of one joint
    children = [j.find("child").get("link") for j in joints]
    assert sorted(children) == sorted(set(children))
    roots = set(links) - set(children)
    assert roots == {"pelvis" if root is None else "world"}
    for j in _movable(robot):
        lim = j.find("limit")
        assert float(lim.get("lower")) < 0 < float(lim.get("upper"))
        assert float(lim.get("effort")) > 0 and float(lim.get("velocity")) > 0
        assert j.find("dynamics") is not None


@pytest.mark.parametrize("root", (None,) + FOOT_ROOTS)
def test_total_mass(model, root):
    robot = _parse(model, root)
    total = sum(float(l.find("inertial/mass").get("value")) for l in robot.findall("link")
                if l.find("inertial") is not None)
    assert total == pytest.approx(64.2, abs=1e-12)
    assert total == pytest.approx(model.config.total_mass, abs=1e-12)


def test_anatomical_joint_names_pelvis_root(model):
    robot = _parse(model, None)
    assert tuple(j.get("name") for j in _movable(robot)) == ANATOMICAL
    assert {l.get("name") for l in robot.findall("link")} == set(BODIES) | set(POINT_FRAMES)


@pytest.mark.parametrize("root", FOOT_ROOTS)
def test_foot_root_names_and_order(model, root):
    robot = _parse(model, root)
    names = tuple(j.get("name") for j in _movable(robot))
    assert names[:2] == ("slip", "pivot")
    assert set(names[2:]) == set(ANATOMICAL)
    # document (depth-first) order of the movable joints is the tree coordinate order
    order = tree_joint_order(model, root)
    assert names == order
    s = root.split("_")[0]
    f = "right" if s == "left" else "left"
    assert order[2:8] == (f"{s}_ankle", f"{s}_knee", f"{s}_hip", f"{f}_hip", f"{f}_knee", f"{f}_ankle")
    assert order == model.tree(side=s).joint_names
    # chain: world -> slider -> support foot -> shank -> thigh -> pelvis
    parent_of = {j.find("child").get("link"): j.find("parent").get("link") for j in robot.findall("joint")}
    assert parent_of["slider"] == "world"
    assert parent_of[f"{s}_foot"] == "slider"
    assert parent_of[f"{s}_shank"] == f"{s}_foot"
    assert parent_of[f"{s}_thigh"] == f"{s}_shank"
    assert parent_of["pelvis"] == f"{s}_thigh"
    assert parent_of[f"{f}_thigh"] == "pelvis"
    links = {l.get("name"): l for l in robot.findall("link")}
    assert links["world"].find("inertial") is None and links["slider"].find("inertial") is None


def test_tree_joint_order_errors(model):
    with pytest.raises(ValueError):
        tree_joint_order(model, None)
    with pytest.raises(ValueError):
        urdf_string(model, root="pelvis_foot")


def _numeric_attrs(robot):
    for el in robot.iter():
        if el.tag in ("origin", "axis"):
            yield el.get("xyz")
        elif el.tag == "mass":
            yield el.get("value")
        elif el.tag == "inertia":
            yield from (el.get(k) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
        elif el.tag == "dynamics":
            yield el.get("damping")


@pytest.mark.parametrize("root", (None,) + FOOT_ROOTS)
def test_full_precision_numbers(model, root):
    """Every dynamic number is written as repr(float): it parses back to the same float and text."""
    robot = _parse(model, root)
    n = 0
    for text in _numeric_attrs(robot):
        for tok in text.split():
            assert repr(float(tok)) == tok
            n += 1
    assert n > 100
    # a number that needs all 17 digits survives
    txt = urdf_string(model, root=root)
    # (the longest of the inertias: which body's needs 17 digits depends on the open choices)
    ixx = max((b.inertia[i][i] for b in model.body.bodies.values() for i in range(3)), key=lambda v: len(repr(v)))
    assert repr(ixx) in txt and len(repr(ixx)) > 15


def test_round_trip_pelvis_root(model):
    body = model.body
    robot = _parse(model, None)
    origin = _world_origins(robot, "pelvis", body.bodies["pelvis"].W_com)
    links = {l.get("name"): l for l in robot.findall("link")}
    for name, b in body.bodies.items():
        inert = links[name].find("inertial")
        assert float(inert.find("mass").get("value")) == b.mass
        assert inert.find("origin").get("rpy") == "0 0 0"
        np.testing.assert_allclose(origin[name] + _vec(inert.find("origin").get("xyz")), b.W_com,
                                   rtol=0, atol=1e-15)
        I = inert.find("inertia")
        B = np.array(b.inertia)
        got = np.array([[float(I.get("ixx")), float(I.get("ixy")), float(I.get("ixz"))],
                        [float(I.get("ixy")), float(I.get("iyy")), float(I.get("iyz"))],
                        [float(I.get("ixz")), float(I.get("iyz")), float(I.get("izz"))]])
        assert np.array_equal(got, B)                           # bit-exact
        assert links[name].find("visual/geometry") is not None
    for j in _movable(robot):
        bj = body.joint(j.get("name"))
        assert j.find("parent").get("link") == bj.parent and j.find("child").get("link") == bj.child
        np.testing.assert_allclose(origin[bj.child], bj.W_origin, rtol=0, atol=1e-15)
        assert tuple(_vec(j.find("axis").get("xyz"))) == bj.axis
        assert float(j.find("dynamics").get("damping")) == body.bodies[bj.child].damping
    for p in POINT_FRAMES:
        np.testing.assert_allclose(origin[p], body.points[p][1], rtol=0, atol=1e-15)


@pytest.mark.parametrize("pivot", ("toe", "heel"))
@pytest.mark.parametrize("root", FOOT_ROOTS)
def test_round_trip_foot_root(model, root, pivot):
    body = model.body
    s = root.split("_")[0]
    tree = model.tree(side=s, pivot=pivot)
    robot = _parse(model, root, pivot=pivot)
    origin = _world_origins(robot, "world", np.zeros(3))
    links = {l.get("name"): l for l in robot.findall("link")}
    movable = _movable(robot)
    np.testing.assert_array_equal(origin["slider"], tree.W_p_root0)
    np.testing.assert_array_equal(origin[f"{s}_foot"], body.points[f"{s}_{pivot}"][1])
    for i, j in enumerate(movable):
        child = j.find("child").get("link")
        assert child == tree.body_names[i] and j.get("name") == tree.joint_names[i]
        assert np.array_equal(_vec(j.find("axis").get("xyz")), tree.axis[i])
        assert float(j.find("dynamics").get("damping")) == tree.damping[i]
        if i >= 2:   # tree joints sit on the anatomical joints
            np.testing.assert_allclose(origin[child], body.joint(tree.joint_names[i]).W_origin,
                                       rtol=0, atol=1e-15)
        if i == 0:
            continue
        b = body.bodies[child]
        inert = links[child].find("inertial")
        assert float(inert.find("mass").get("value")) == b.mass == tree.mass[i]
        assert np.array_equal(_vec(inert.find("origin").get("xyz")), tree.com[i])
        np.testing.assert_allclose(origin[child] + tree.com[i], b.W_com, rtol=0, atol=1e-15)
        I = inert.find("inertia")
        got = np.array([[float(I.get("ixx")), float(I.get("ixy")), float(I.get("ixz"))],
                        [float(I.get("ixy")), float(I.get("iyy")), float(I.get("iyz"))],
                        [float(I.get("ixz")), float(I.get("iyz")), float(I.get("izz"))]])
        assert np.array_equal(got, np.array(b.inertia))
    for p in POINT_FRAMES:
        np.testing.assert_allclose(origin[p], body.points[p][1], rtol=0, atol=1e-15)
    # support-leg joints are flagged as sign-reversed
    txt = urdf_string(model, root=root, pivot=pivot)
    for jn in (f"{s}_ankle", f"{s}_knee", f"{s}_hip"):
        assert f"NEGATIVE of the anatomical {jn}" in txt


def test_visual_geometry(model):
    robot = _parse(model, None)
    links = {l.get("name"): l for l in robot.findall("link")}
    assert float(links["head"].find("visual/geometry/sphere").get("radius")) == model.config.head_radius
    assert tuple(_vec(links["upper_body"].find("visual/geometry/box").get("size"))) == model.config.upper_body_box
    cyl = links["left_thigh"].find("visual/geometry/cylinder")
    assert float(cyl.get("length")) == model.config.links["upper_leg"].length
    foot = links["right_foot"].find("visual")
    assert float(foot.find("geometry/cylinder").get("length")) == model.config.choice("foot_length")
    assert _vec(foot.find("origin").get("rpy"))[0] == pytest.approx(math.pi / 2)
