"""The combined controller (Eqs. 16-24): readable reference, compiled form, each term alone."""

import math

import numpy as np
import pytest

from biped_control.combined import combined_torque
from biped_control.compiled import ROW_EXTRA, combined_torque_k, pack_params, tree_points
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
                              np.int64(hb), hoff, roff, ws, np.zeros((18, 3, 3)), np.zeros((18, 3)), np.zeros(18 + ROW_EXTRA),
                              b)
            assert np.abs(a - b).max() < 1e-11
            assert a[0] == 0.0 and a[1] == 0.0
    with pytest.raises(ValueError, match="ROW_EXTRA"):      # a scratch row without its tail
        combined_torque_k(kt, q, W_root, t, t2, ref.W_p_start.copy(), side == "right", True, P, IV, np.int64(hb),
                          hoff, roff, ws, np.zeros((18, 3, 3)), np.zeros((18, 3)), np.zeros(18), b)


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


def test_feedforward_follows_eqs_18_to_23_at_known_phases(model):
    """feedforward_torque against the paper's Eqs. 18-23 at phases where each waveform has a
    known value (zero, crest, trough, the cosine's start), with the paper's amplitudes
    (config/model.yaml: A_t2 = 10, A_t3 = 10, A_t51 = 20, A_t52 = 15, A_t6 = 20,
    A_t71 = 60, A_t72 = 40, A_t73 = 0, A_w8 = 50 N m) written out here, not read from the
    code: tau_t2 = D A sin, tau_t3 and tau_t6 = D(-A + A sin) (never positive, -D A at the
    zero phase, 0 at the crest, -2 D A at the trough), tau_t5 = D A cos (A_t51 before
    t = 1 s, A_t52 from then), tau_t7 by the three cases of Eq. 22, tau_w8 = +-D A sin by
    the support side (Eq. 23); every other coordinate carries nothing."""
    cfg = with_choices(model.config, sign_t2=1, sign_t3=1, sign_t5=1, sign_t6=1, sign_t7=1, sign_w8=1)
    p = control_params(cfg, case=3)            # D = 1.2
    D = 1.2
    assert p.d == D
    f = p.ff

    def ff(s, *, t=None, q7=0.0, floating=True, side="right"):
        t2 = 0.5
        tau = feedforward_torque(t=t2 + s if t is None else t, t2=t2 if t is None else t - s, q7=q7,
                                 free_floating=floating, support_side=side, params=p)
        assert tau.shape == (18,) and tau.dtype == float
        assert np.all(tau[[0, 1, 4] + list(range(9, 18))] == 0.0)
        return tau

    quarter = lambda w: (math.pi / 2) / w          # the sine's crest
    # Eq. 18: 0 at the exchange, +D A_t2 a quarter period later, -D A_t2 three quarters later
    assert ff(0.0)[2] == 0.0
    assert ff(quarter(f["w_t2"]))[2] == pytest.approx(D * 10.0, rel=1e-12)
    assert ff(3 * quarter(f["w_t2"]))[2] == pytest.approx(-D * 10.0, rel=1e-12)
    # Eqs. 19 and 21: -D A at the exchange, 0 at the crest, -2 D A at the trough, never > 0
    for idx, w, A in ((3, f["w_t3"], 10.0), (6, f["w_t6"], 20.0)):
        assert ff(0.0)[idx] == pytest.approx(-D * A, rel=1e-12)
        assert ff(quarter(w))[idx] == pytest.approx(0.0, abs=1e-12)
        assert ff(3 * quarter(w))[idx] == pytest.approx(-2 * D * A, rel=1e-12)
        assert max(ff(s)[idx] for s in np.linspace(0, 4 * quarter(w), 41)) <= 1e-12
    # Eq. 20: D A cos, the amplitude and frequency switched at the absolute time t = 1 s
    assert ff(0.0, t=0.9)[5] == pytest.approx(D * 20.0, rel=1e-12)
    assert ff(0.0, t=1.0)[5] == pytest.approx(D * 15.0, rel=1e-12)
    assert ff(quarter(f["w_t51"]), t=0.95)[5] == pytest.approx(0.0, abs=1e-12)
    assert ff(quarter(f["w_t52"]), t=1.5)[5] == pytest.approx(0.0, abs=1e-12)
    assert ff(2 * quarter(f["w_t52"]), t=1.5)[5] == pytest.approx(-D * 15.0, rel=1e-12)
    # Eq. 22: floating with q7 <= 0.6 -> +D A_t71; contacting with q7 >= 0.35 -> -D A_t72;
    # otherwise D A_t73 (= 0)
    assert ff(0.2, q7=0.6, floating=True)[7] == pytest.approx(D * 60.0, rel=1e-12)
    assert ff(0.2, q7=0.61, floating=True)[7] == 0.0
    assert ff(0.2, q7=0.35, floating=False)[7] == pytest.approx(-D * 40.0, rel=1e-12)
    assert ff(0.2, q7=0.34, floating=False)[7] == 0.0
    # Eq. 23: + on the right foot, - on the left, crest D A_w8
    s8 = quarter(f["w_w8"])
    assert ff(s8, side="right")[8] == pytest.approx(D * 50.0, rel=1e-12)
    assert ff(s8, side="left")[8] == pytest.approx(-D * 50.0, rel=1e-12)
    # the signs of the open choices flip their own term only
    for name, idx, s in (("sign_t2", 2, 0.1), ("sign_t5", 5, 0.1), ("sign_w8", 8, 0.1)):
        q = control_params(with_choices(cfg, **{name: -1}), case=3)
        a = ff(s)
        b = feedforward_torque(t=0.5 + s, t2=0.5, q7=0.0, free_floating=True, support_side="right", params=q)
        assert b[idx] == -a[idx] != 0.0


def test_bad_gains_and_cases(model):
    with pytest.raises(ControlError, match="unknown case 7"):
        control_params(model.config, case=7)
    with pytest.raises(ControlError, match="negative"):
        control_params(model.config, kpz=-1.0, d=1.0)
    with pytest.raises(ControlError, match="both"):
        control_params(model.config, kpz=1000.0)
