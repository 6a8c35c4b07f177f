"""Newton-Euler reference (biped_sim.newton_euler) and kinematics against Pinocchio.

Pinocchio's model is built from the support-foot-rooted URDF of biped_sim.urdf, so
this also checks that the URDF is the tree.  Tolerances are absolute: M entries are
O(1..100) kg m^2 and bias entries O(1..1000) N m; observed errors are ~1e-13.
"""

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from biped_sim import kinematics, newton_euler  # noqa: E402
from biped_sim.config import load_model, with_choices  # noqa: E402
from biped_sim.model import model_from_config  # noqa: E402
from biped_sim.pinocchio_ref import (  # noqa: E402
    M_pin, bias_pin, build_pinocchio, forward_point, pinocchio_step, time_pinocchio_step, to_pin, to_tree,
)

SEEDS = range(20)
ROOTS = ("left_foot", "right_foot")
VARIANTS = ("roll", "twist")
TOL = 1e-9


@pytest.fixture(scope="module")
def models():
    cfg = load_model()
    out = {v: model_from_config(with_choices(cfg, q8_axis=v)) for v in VARIANTS}
    assert out["roll"].body.joint("waist").axis == (0.0, 1.0, 0.0)
    assert out["twist"].body.joint("waist").axis == (0.0, 0.0, 1.0)
    return out


@pytest.fixture(scope="module")
def pin_models(models):
    return {(v, r): build_pinocchio(models[v], r) for v in VARIANTS for r in ROOTS}


def _state(seed):
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 0.5, 18), rng.normal(0.0, 1.0, 18)


def _tree(models, variant, root):
    return models[variant].tree(side=root.split("_")[0], pivot="toe")


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("root", ROOTS)
def test_index_map(models, pin_models, variant, root):
    pm, _, idx = pin_models[(variant, root)]
    assert pm.nq == pm.nv == 18
    tree = _tree(models, variant, root)
    for i, name in enumerate(tree.joint_names):
        assert pm.idx_vs[pm.getJointId(name)] == idx[i]
    assert np.allclose(pm.gravity.linear, [0.0, 0.0, -9.81])
    assert sum(I.mass for I in pm.inertias) == pytest.approx(64.2, abs=1e-12)
    x = np.arange(18.0)
    np.testing.assert_array_equal(to_tree(idx, to_pin(idx, x)), x)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("root", ROOTS)
def test_mass_matrix_and_bias(models, pin_models, variant, root):
    pm, pd, idx = pin_models[(variant, root)]
    tree = _tree(models, variant, root)
    for seed in SEEDS:
        q, qd = _state(seed)
        M_ne = newton_euler.mass_matrix(tree, q=q)
        M_p = M_pin(pm, pd, idx, q)
        assert np.abs(M_ne - M_p).max() < TOL, (seed, np.abs(M_ne - M_p).max())
        b_ne = newton_euler.bias(tree, q=q, qd=qd)
        b_p = bias_pin(pm, pd, idx, q, qd)
        assert np.abs(b_ne - b_p).max() < TOL, (seed, np.abs(b_ne - b_p).max())
        # gravity alone
        g_ne = newton_euler.bias(tree, q=q, qd=np.zeros(18))
        g_p = to_tree(idx, pin.computeGeneralizedGravity(pm, pd, to_pin(idx, q)))
        assert np.abs(g_ne - g_p).max() < TOL


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("root", ROOTS)
def test_energy_identities(models, pin_models, variant, root):
    """KE = 1/2 qd^T M qd (M from newton_euler) and g = dV/dq (numerical gradient)."""
    pm, pd, idx = pin_models[(variant, root)]
    tree = _tree(models, variant, root)
    for seed in list(SEEDS)[:5]:
        q, qd = _state(seed)
        M = newton_euler.mass_matrix(tree, q=q)
        ke_ne = 0.5 * qd @ M @ qd
        ke_pin = pin.computeKineticEnergy(pm, pd, to_pin(idx, q), to_pin(idx, qd))
        # independent of both: sum over bodies from biped_sim.kinematics velocities
        fr = kinematics.forward_kinematics(tree, q=q)
        vel = kinematics.velocities(tree, q=q, qd=qd, frames=fr)
        ke_kin = 0.0
        for i in range(18):
            I_W = fr.W_R[i] @ tree.inertia[i] @ fr.W_R[i].T
            ke_kin += 0.5 * tree.mass[i] * vel.W_v_com[i] @ vel.W_v_com[i] + 0.5 * vel.W_omega[i] @ I_W @ vel.W_omega[i]
        assert ke_ne == pytest.approx(ke_pin, rel=1e-12, abs=1e-12)
        assert ke_ne == pytest.approx(ke_kin, rel=1e-12, abs=1e-12)
        # gravity torque = gradient of V = sum m g z_com (central differences)
        g_ne = newton_euler.bias(tree, q=q, qd=np.zeros(18))

        def V(qq):
            return tree.gravity * tree.mass @ kinematics.forward_kinematics(tree, q=qq).W_com[:, 2]

        h = 1e-6
        grad = np.array([(V(q + h * e) - V(q - h * e)) / (2 * h) for e in np.eye(18)])
        np.testing.assert_allclose(g_ne, grad, rtol=0, atol=1e-6)
        assert V(q) == pytest.approx(pin.computePotentialEnergy(pm, pd, to_pin(idx, q)), rel=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("root", ROOTS)
def test_point_kinematics(models, pin_models, variant, root):
    pm, pd, idx = pin_models[(variant, root)]
    tree = _tree(models, variant, root)
    for seed in SEEDS:
        q, _ = _state(seed)
        for point in ("head_top", "left_toe", "right_toe", "left_heel", "right_heel"):
            p_kin = kinematics.point_position(tree, q=q, point=point)
            p_pin = forward_point(pm, pd, idx, q, point)
            assert np.abs(p_kin - p_pin).max() < 1e-12, (seed, point)


def test_pinocchio_step_matches_newton_euler(models, pin_models):
    pm, pd, idx = pin_models[("roll", "left_foot")]
    tree = _tree(models, "roll", "left_foot")
    q, qd = _state(3)
    tau = np.random.default_rng(99).normal(0.0, 5.0, 18)
    dt = models["roll"].config.sampling_time_s
    qn, vn = pinocchio_step(pm, pd, to_pin(idx, q), to_pin(idx, qd), to_pin(idx, tau), dt)
    a = np.linalg.solve(newton_euler.mass_matrix(tree, q=q), tau - newton_euler.bias(tree, q=q, qd=qd))
    np.testing.assert_allclose(to_tree(idx, vn), qd + dt * a, rtol=0, atol=1e-11)
    np.testing.assert_allclose(to_tree(idx, qn), q + dt * (qd + dt * a), rtol=0, atol=1e-13)


def test_time_pinocchio_step(models):
    us = time_pinocchio_step(models["roll"], n_steps=200)
    assert 0.0 < us < 1e5


@pytest.mark.parametrize("root", ROOTS)
def test_heel_pivot(models, root):
    m = models["roll"]
    pm, pd, idx = build_pinocchio(m, root, pivot="heel")
    tree = m.tree(side=root.split("_")[0], pivot="heel")
    for seed in list(SEEDS)[:5]:
        q, qd = _state(seed)
        assert np.abs(newton_euler.mass_matrix(tree, q=q) - M_pin(pm, pd, idx, q)).max() < TOL
        assert np.abs(newton_euler.bias(tree, q=q, qd=qd) - bias_pin(pm, pd, idx, q, qd)).max() < TOL
        p = kinematics.point_position(tree, q=q, point="head_top")
        assert np.abs(p - forward_point(pm, pd, idx, q, "head_top")).max() < 1e-12


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("root", ROOTS)
def test_pelvis_urdf_matches_tree_with_anatomical_signs(models, variant, root):
    """The pelvis-rooted URDF at the anatomical angles (tree angle = sign * anatomical)
    puts every point where the foot-rooted tree does, seen from the pelvis frame."""
    from biped_sim.urdf import urdf_string

    m = models[variant]
    tree = _tree(models, variant, root)
    pm = pin.buildModelFromXML(urdf_string(m, root=None))
    pd = pm.createData()
    assert pm.nq == 16
    pelvis_origin = np.array(m.body.bodies["pelvis"].W_com)
    support_hip = np.array(m.body.joint(f"{root.split('_')[0]}_hip").W_origin)
    for seed in list(SEEDS)[:5]:
        q, _ = _state(seed)
        qa = np.zeros(pm.nq)
        for i in range(2, 18):
            qa[pm.idx_qs[pm.getJointId(tree.joint_names[i])]] = tree.sign[i] * q[i]
        pin.framesForwardKinematics(pm, pd, qa)
        fr = kinematics.forward_kinematics(tree, q=q)
        R4, p4 = fr.W_R[4], fr.W_p[4]        # pelvis frame (origin on the support hip)
        for point in ("head_top", "left_toe", "right_toe", "left_heel", "right_heel"):
            W = kinematics.point_position(tree, q=q, point=point, frames=fr)
            in_pelvis = R4.T @ (W - p4) + support_hip - pelvis_origin
            got = pd.oMf[pm.getFrameId(point)].translation
            assert np.abs(in_pelvis - got).max() < 1e-12, (seed, point)
