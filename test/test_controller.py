"""The combined controller (Eqs. 16-24): readable reference, compiled form, each term alone."""

import math

import numpy as np
import pytest

from biped_control.combined import combined_torque
from biped_control.compiled import combined_torque_k, pack_params, tree_points
from biped_control.feedforward import feedforward_torque
from biped_control.params import control_params
from biped_control.visual_lifting import Reference, support_reference, visual_lifting_torque
from biped_control.errors import ControlError
from biped_sim import kernel as K
from biped_sim.config import with_choices
from biped_sim.kinematics import point_jacobian, point_position
from biped_sim.model import model_from_config
from biped_sim.tree import HEAD_CHAIN, Root

VARIANTS = [
    {},
    {"psi_reference": "ankle", "psi_reference_offset": 0.3, "psi_point": "head_centre", "psi_reference_slide_time": 0.35},
    {"psi_reference": "toe", "psi_axes": "head_fixed", "sign_t5": -1, "sign_w8": -1},
    {"psi_reference": "heel", "sign_t6": -1, "sign_t7": -1, "sign_t2": -1, "sign_t3": -1},
]


@pytest.mark.parametrize("over", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default")
@pytest.mark.parametrize("side", ["left", "right"])
def test_compiled_matches_reference(model, rng, over, side):
    m = model_from_config(with_choices(model.config, **over))
    tree = m.tree(Root(side, "toe"))
    cp = control_params(m.config, case=3)
    kt, ws = K.pack(tree), K.workspace(18)
    P, IV = pack_params(cp)
    hb, hoff, roff = tree_points(tree, cp)
    for k in range(5):
        q = rng.normal(size=18) * 0.3
        W_root = np.array([0.1, 0.4, 0.0])
        t, t2 = 0.3 + 0.5 * k, 0.2 + 0.1 * k
        ref = Reference(W_p_start=np.array([0.05, 0.2, 0.0]), t2=t2)
        for floating in (True, False):
            a = combined_torque(tree, q=q, W_p_root=W_root, t=t, ref=ref, free_floating=floating, params=cp)
            b = np.zeros(18)
            combined_torque_k(kt, q, W_root, t, t2, ref.W_p_start.copy(), side == "right", floating, P, IV,
                              np.int64(hb), hoff, roff, ws, np.zeros((18, 3, 3)), np.zeros((18, 3)), np.zeros(18), b)
            assert np.abs(a - b).max() < 1e-11
            assert a[0] == 0.0 and a[1] == 0.0


def test_visual_lifting_is_jacobian_transpose_of_the_head_force(model, rng):
    tree = model.tree()
    cp = control_params(model.config, case=5)
    q = rng.normal(size=18) * 0.2
    ref = Reference(W_p_start=support_reference(tree, q=q, W_p_root=np.zeros(3), params=cp), t2=0.0)
    tau = visual_lifting_torque(tree, q=q, W_p_root=np.zeros(3), t=10.0, ref=ref, params=cp)
    head = point_position(tree, q=q, point=cp.psi_point, W_p_root=np.zeros(3))
    psi = head - support_reference(tree, q=q, W_p_root=np.zeros(3), params=cp)
    F = np.array(cp.kp) * (np.array(cp.psi_desired) - psi)
    J = point_jacobian(tree, q=q, point=cp.psi_point)
    expect = np.zeros(18)
    for j in HEAD_CHAIN:
        expect[j] = J[:, j] @ F
    expect[1] = 0.0
    assert np.allclose(tau, expect, atol=1e-12)
    # only the head chain (Eq. 17) gets torque; joint 1 (free pivot) none
    nz = set(np.nonzero(tau)[0])
    assert nz <= set(HEAD_CHAIN) - {1}
    # the lifting force of the upright robot is ~1.05 body weights (model card)
    up = point_position(tree, q=np.zeros(18), point="head_top")
    assert cp.kp[2] * (2.30 - up[2]) / (64.2 * 9.81) == pytest.approx(1.048, abs=0.01)


def test_feedforward_terms_in_isolation(model):
    # the formulas as the paper writes them: every sign open choice +1 (the model file's
    # defaults may flip some; test_feedforward_scales_with_d_and_signs_flip_each_term checks those)
    cfg = with_choices(model.config, **{f"sign_{k}": 1 for k in ("t2", "t3", "t5", "t6", "t7", "w8")})
    cp = control_params(cfg, case=5)                   # D = 1.0
    f = cp.ff
    # at the exchange instant t = t2: sin terms are 0, cos terms 1
    tau = feedforward_torque(t=2.0, t2=2.0, q7=0.0, free_floating=True, support_side="left", params=cp)
    assert tau[2] == 0.0                                   # Eq. 18
    assert tau[3] == pytest.approx(-f["A_t3"])              # Eq. 19: D(-A + A sin 0)
    assert tau[5] == pytest.approx(f["A_t52"])              # Eq. 20, t >= 1 s
    assert tau[6] == pytest.approx(-f["A_t6"])              # Eq. 21
    assert tau[7] == pytest.approx(f["A_t71"])              # Eq. 22, floating, q7 <= 0.6
    assert tau[8] == 0.0                                   # Eq. 23
    assert set(np.nonzero(tau)[0]) <= {2, 3, 5, 6, 7, 8}
    # before 1 s Eq. 20 uses A_t51 and w_t51
    early = feedforward_torque(t=0.2, t2=0.0, q7=0.0, free_floating=True, support_side="left", params=cp)
    assert early[5] == pytest.approx(f["A_t51"] * math.cos(f["w_t51"] * 0.2))
    # Eq. 22 branches
    assert feedforward_torque(t=2, t2=2, q7=0.7, free_floating=True, support_side="left", params=cp)[7] == 0.0
    assert feedforward_torque(t=2, t2=2, q7=0.4, free_floating=False, support_side="left",
                              params=cp)[7] == pytest.approx(-f["A_t72"])
    # Eq. 23 flips with the support side; quarter period of w_w8
    s = math.pi / 2 / f["w_w8"]
    r = feedforward_torque(t=2 + s, t2=2, q7=0.0, free_floating=True, support_side="right", params=cp)
    l_ = feedforward_torque(t=2 + s, t2=2, q7=0.0, free_floating=True, support_side="left", params=cp)
    assert r[8] == pytest.approx(f["A_w8"]) and l_[8] == pytest.approx(-f["A_w8"])


def test_feedforward_scales_with_d_and_signs_flip_each_term(model):
    base = control_params(model.config, case=5)
    t = dict(t=1.3, t2=1.05, q7=0.1, free_floating=True, support_side="right")
    a = feedforward_torque(params=base, **t)
    b = feedforward_torque(params=control_params(model.config, case=3), **t)   # D = 1.2
    assert np.allclose(b, 1.2 * a)
    for name, idx in (("sign_t2", 2), ("sign_t3", 3), ("sign_t5", 5), ("sign_t6", 6), ("sign_t7", 7), ("sign_w8", 8)):
        flipped = control_params(with_choices(model.config, **{name: -int(model.config.choice(name))}), case=5)
        c = feedforward_torque(params=flipped, **t)
        assert c[idx] == pytest.approx(-a[idx])
        others = [i for i in range(18) if i != idx]
        assert np.array_equal(c[others], a[others])


def test_feedforward_torques_move_their_joints(model):
    """Each term alone, applied to the robot from rest with the support foot locked,
    accelerates its own joint in its sign's direction (the isolation check of the issue)."""
    from biped_sim.dynamics import LOCK_SURFACE, Dynamics
    from biped_sim.plant import initial_state
    root, q, qd, _ = initial_state(model)
    d = Dynamics(model.tree(root))
    g0 = d.forward_dynamics(q=q, qd=qd, tau=np.zeros(18), locked=LOCK_SURFACE)
    for idx in (2, 3, 5, 6, 7, 8):
        tau = np.zeros(18)
        tau[idx] = 10.0
        acc = d.forward_dynamics(q=q, qd=qd, tau=tau, locked=LOCK_SURFACE) - g0
        assert acc[idx] > 0.0


def test_bad_gains_and_cases(model):
    with pytest.raises(ControlError, match="unknown case 7"):
        control_params(model.config, case=7)
    with pytest.raises(ControlError, match="negative"):
        control_params(model.config, kpz=-1.0, d=1.0)
    with pytest.raises(ControlError, match="both"):
        control_params(model.config, kpz=1000.0)
