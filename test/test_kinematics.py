"""Forward kinematics, velocities and point Jacobians (pure unit tests of the core)."""

import numpy as np
import pytest

from biped_sim.kinematics import forward_kinematics, point_jacobian, point_position, velocities
from biped_sim.tree import HEAD_CHAIN

from conftest import ALL_ROOTS, random_state


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_zero_pose_geometry(model, root):
    t = model.tree(root)
    q = np.zeros(t.n)
    assert point_position(t, q=q, point="head_top")[2] == pytest.approx(1.70, abs=1e-12)
    for side in ("left", "right"):
        for pt in ("toe", "heel"):
            assert point_position(t, q=q, point=f"{side}_{pt}")[2] == pytest.approx(0.0, abs=1e-12)
    toe = point_position(t, q=q, point="left_toe")
    heel = point_position(t, q=q, point="left_heel")
    assert toe[1] - heel[1] == pytest.approx(model.config.choice("foot_length"), abs=1e-12)
    assert t.mass.sum() == pytest.approx(64.2, abs=1e-12)
    fr = forward_kinematics(t, q=q)
    # every body frame is world-parallel at q = 0 (the convention of biped_sim.tree)
    assert np.allclose(fr.W_R, np.eye(3), atol=1e-15)


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_jacobian_matches_finite_differences(model, root, rng):
    t = model.tree(root)
    for _ in range(3):
        q, _ = random_state(rng)
        for name in ("head_top", "head_centre", "free_toe", "free_heel"):
            J = point_jacobian(t, q=q, point=name)
            Jn = np.zeros_like(J)
            h = 1e-6
            for j in range(t.n):
                dq = np.zeros(t.n)
                dq[j] = h
                Jn[:, j] = (point_position(t, q=q + dq, point=name) - point_position(t, q=q - dq, point=name)) / (2 * h)
            assert np.abs(J - Jn).max() < 1e-8


def test_head_jacobian_spans_the_head_chain(tree, rng):
    q, _ = random_state(rng)
    J = point_jacobian(tree, q=q, point="head_top")
    nonzero = set(np.nonzero(np.abs(J).sum(axis=0) > 1e-12)[0])
    # J_h of Eq. 17 spans q1..q4, q8, q9, q10, q17 (and the slip y1 when it is free)
    assert nonzero == set(HEAD_CHAIN) | {0}


def test_velocities_match_finite_differences(tree, rng):
    q, qd = random_state(rng)
    h = 1e-6
    v = velocities(tree, q=q, qd=qd)
    fa = forward_kinematics(tree, q=q + h * qd)
    fb = forward_kinematics(tree, q=q - h * qd)
    assert np.abs(v.W_v_com - (fa.W_com - fb.W_com) / (2 * h)).max() < 1e-7
    # angular velocity from dR/dt R^T
    for i in range(tree.n):
        Rd = (fa.W_R[i] - fb.W_R[i]) / (2 * h)
        W = Rd @ forward_kinematics(tree, q=q).W_R[i].T
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.abs(w - v.W_omega[i]).max() < 1e-7
