"""The walking cycle as a stride: the stride map of an alternating (period-2) walk, the mirrored
step map of a symmetric one, and the transient criterion relative to the cycle's size."""

import numpy as np
import pytest

from biped_control.floquet import analyse_cycle, settled_from, transient_length

NAMES = ('waist', 'waist_dot', 'stance_hip', 'swing_hip', 'stance_hip_dot', 'swing_hip_dot')
SCALE = np.array([0.3, 0.4, 0.2, 0.2, 1.0, 1.0])
MIRROR = np.array([-1.0, -1.0, 1.0, 1.0, 1.0, 1.0])      # the waist q8 flips with the support side
X_LEFT = np.array([-0.40, -0.50, 0.30, -0.20, 0.80, -1.10])


def _contraction(rng, radius):
    J = rng.normal(size=(6, 6))
    return J * (radius / max(abs(np.linalg.eigvals(J))))


def alternating_walk(rng, *, J_left, J_right, x_left, x_right, K=60, dev0=0.2, noise=None):
    """Exchange states of a walk whose step maps alternate: x_{k+1} = x*_{s'} + J_s (x_k - x*_s)."""
    fp = {'left': x_left, 'right': x_right}
    J = {'left': J_left, 'right': J_right}
    sides = ['left' if k % 2 == 0 else 'right' for k in range(K)]
    x = x_left + dev0 * SCALE * rng.uniform(-1, 1, size=6)
    X = []
    for k, s in enumerate(sides):
        X.append(x)
        if k + 1 < K:
            nxt = sides[k + 1]
            x = fp[nxt] + J[s] @ (x - fp[s])
            if noise is not None:
                x = x + noise(k)
    t = np.arange(1, K + 1, dtype=np.int64) * 600_000_000
    return t, np.array(X), sides


def _sorted(c):
    return np.sort_complex(np.asarray(c, complex))


def _mult(d):
    return _sorted([complex(*m) for m in d['multipliers']])


def test_stride_map_of_an_alternating_walk_recovers_its_multipliers(rng):
    J_left, J_right = _contraction(rng, 0.9), _contraction(rng, 0.8)
    x_right = MIRROR * X_LEFT + np.array([0.0, 0.0, 0.05, -0.03, 0.1, 0.0])   # not the mirror image
    t, X, sides = alternating_walk(rng, J_left=J_left, J_right=J_right, x_left=X_LEFT, x_right=x_right)
    # the states over every exchange alternate: a per-exchange criterion never sees them settle
    assert transient_length(X=X, tol=0.1) is None
    st = analyse_cycle(t_ns=t, X=X, sides=sides, scale=SCALE, mirror=MIRROR, names=NAMES)
    expect = {'left': _sorted(np.linalg.eigvals(J_right @ J_left)),
              'right': _sorted(np.linalg.eigvals(J_left @ J_right))}
    stride = st['stride']
    for s in ('left', 'right'):
        got = _mult(stride['by_side'][s])
        assert np.max(np.abs(got - expect[s])) < 1e-6, s
        fp = stride['by_side'][s]['fixed_point']
        assert np.allclose([fp[n] for n in NAMES], {'left': X_LEFT, 'right': x_right}[s], atol=1e-6)
    assert stride['dimension'] == 6 and stride['side_disagreement'] < 1e-6
    assert st['max_multiplier_modulus'] == pytest.approx(max(abs(expect['left'])), abs=1e-6)
    assert st['stable'] is True
    k0 = st['transient_steps']
    assert 0 < k0 < 40 and st['transient_time_s'] == pytest.approx(t[k0] * 1e-9)
    assert st['spread'] < 0.1
    # the right side is not the mirror image of the left: period 2 even mirrored
    assert st['symmetric'] is False and st['mirrored']['period'] == 2 and st['mirrored']['map'] is None
    assert st['asymmetry']['largest'] == 'stance_hip'      # 0.05 of 0.2: the largest relative
    assert st['asymmetry']['distance'] == pytest.approx(np.linalg.norm((X_LEFT - MIRROR * x_right) / SCALE),
                                                        rel=1e-6)


def test_a_mirrored_symmetric_gait_is_period_one(rng):
    D = np.diag(MIRROR)
    J_left = _contraction(rng, 0.85)
    J_right = D @ J_left @ D            # the right step is the mirror image of the left one
    t, X, sides = alternating_walk(rng, J_left=J_left, J_right=J_right, x_left=X_LEFT, x_right=MIRROR * X_LEFT)
    st = analyse_cycle(t_ns=t, X=X, sides=sides, scale=SCALE, mirror=MIRROR, names=NAMES)
    assert st['symmetric'] is True and st['asymmetry']['distance'] < 1e-6
    mir = st['mirrored']
    assert mir['period'] == 1 and mir['reason'] is None
    # the mirrored step map is D J_left; its square is the stride map J_right J_left
    mu = _mult(mir['map'])
    assert np.max(np.abs(mu - _sorted(np.linalg.eigvals(D @ J_left)))) < 1e-6
    assert np.allclose(sorted(mir['stride_equivalent_moduli']),
                       sorted(np.abs(np.linalg.eigvals(J_right @ J_left))), atol=1e-6)
    assert np.allclose(sorted(mir['stride_equivalent_moduli']), sorted(st['stride']['moduli']), atol=1e-6)
    fp = mir['map']['fixed_point']
    assert np.allclose([fp[n] for n in NAMES], X_LEFT, atol=1e-6)
    assert mir['transient_steps'] is not None


def test_small_chaotic_scatter_settles_relative_to_the_cycle_size(rng):
    """A short transient, then scatter of 2 % of the cycle size: settled (the record's own
    spread, which is the scatter itself, would never call it settled)."""
    J = _contraction(rng, 0.3)
    noise = lambda k: 0.02 * SCALE * rng.uniform(-1, 1, size=6)   # noqa: E731
    t, X, sides = alternating_walk(rng, J_left=J, J_right=J, x_left=X_LEFT, x_right=MIRROR * X_LEFT,
                                   dev0=0.3, noise=noise)
    st = settled_from(X, scale=SCALE, groups=sides, tol=0.1, names=NAMES)
    assert st.step is not None and st.step < 10
    left = np.array(sides) == 'left'
    assert transient_length(X=X[left], tol=0.1) is None      # the old criterion, per side even
    res = analyse_cycle(t_ns=t, X=X, sides=sides, scale=SCALE, mirror=MIRROR, names=NAMES)
    assert res['transient_steps'] == st.step and res['symmetric'] is True


def test_the_coordinate_that_does_not_settle_is_named(rng):
    J = _contraction(rng, 0.3)
    # the swing hip rate keeps scattering by 30 % of its cycle size, the rest by 1 %
    amp = 0.01 * SCALE
    amp[5] = 0.3 * SCALE[5]
    noise = lambda k: amp * rng.uniform(-1, 1, size=6)   # noqa: E731
    t, X, sides = alternating_walk(rng, J_left=J, J_right=J, x_left=X_LEFT, x_right=MIRROR * X_LEFT, noise=noise)
    st = settled_from(X, scale=SCALE, groups=sides, tol=0.1, names=NAMES, units=['rad', 'rad/s'] * 3)
    assert st.step is None and st.failing == 'swing_hip_dot' and st.excess > 0.1
    assert 'swing_hip_dot does not settle' in st.message and 'of its cycle size 1 rad/s' in st.message
    res = analyse_cycle(t_ns=t, X=X, sides=sides, scale=SCALE, mirror=MIRROR, names=NAMES)
    assert res['transient_steps'] is None and res['failing_coordinate'] == 'swing_hip_dot'
    assert 'swing_hip_dot does not settle' in res['reason'] and res['stride'] is None


def test_too_few_exchanges_per_side():
    X = np.zeros((7, 6))
    res = analyse_cycle(t_ns=np.arange(7), X=X, sides=['left', 'right'] * 3 + ['left'], scale=SCALE,
                        mirror=MIRROR, names=NAMES)
    assert res['transient_steps'] is None and '3 right-support' in res['reason']
    with pytest.raises(ValueError, match='positive'):
        settled_from(X, scale=np.zeros(6))


# ------------------------------------------------------------ the model's reflection, the report


@pytest.mark.parametrize('axis', ['twist', 'roll'])
def test_mirror_map_is_the_models_reflection(model, rng, axis):
    """Forward kinematics: the mirror image of a left-support pose, x -> -x, is the right-support
    tree at the mirrored coordinates, body by body (arms swapped)."""
    from biped_sim.config import with_choices
    from biped_sim.kinematics import forward_kinematics
    from biped_sim.model import model_from_config
    from biped_sim.tree import Root
    from vla_biped.analysis.report import mirror_map, mirror_state, section_mirror

    m = model_from_config(with_choices(model.config, q8_axis=axis))
    perm, sign = mirror_map(m)
    L, R = m.tree(Root('left', 'toe')), m.tree(Root('right', 'toe'))
    Mx = np.diag([-1.0, 1.0, 1.0])
    for _ in range(3):
        q = rng.normal(size=18) * 0.5
        fl = forward_kinematics(L, q=q)
        fr = forward_kinematics(R, q=mirror_state(q, perm, sign))
        assert np.allclose(fl.W_com @ Mx, fr.W_com[perm], atol=1e-12)
        assert np.allclose(mirror_state(mirror_state(q, perm, sign), perm, sign), q)
    flipped = {i for i in range(18) if sign[i] < 0}
    assert flipped == {8, 10}          # the waist (roll or twist) and the trunk roll
    assert list(perm[11:17]) == [14, 15, 16, 11, 12, 13]
    assert list(section_mirror(m)) == [-1, -1, 1, 1, 1, 1]


def _fake_replay(X, sides, *, dt_ns=200_000, step_ns=600_000_000):
    """What cycle_stability reads of a Replay: the exchange states (tree coordinates, the
    section's from X), a log and tree-coordinate log whose swings give the cycle size."""
    from types import SimpleNamespace

    from biped_sim.log import L_LEN, L_Q, L_Q8, L_QD8, L_T
    from vla_biped.analysis.replay import LOG_COLS, QLOG_EVERY, ExchangeState
    from biped_sim.tree import Root

    ex = []
    for k, (x, s) in enumerate(zip(X, sides)):
        q, qd = np.zeros(18), np.zeros(18)
        q[[8, 4, 5]] = x[[0, 2, 3]]
        qd[[8, 4, 5]] = x[[1, 4, 5]]
        ex.append(ExchangeState((k + 1) * step_ns, Root(s, 'toe'), q, qd))
    n = len(X) * step_ns // dt_ns
    tt = np.arange(n) * dt_ns
    w = 2 * np.pi / (2 * step_ns * 1e-9)
    log = np.zeros((n, LOG_COLS))
    log[:, L_T] = tt
    log[:, L_Q8] = 0.4 * np.sin(w * tt * 1e-9)
    log[:, L_QD8] = 0.4 * w * np.cos(w * tt * 1e-9)
    qlog = np.zeros((n // QLOG_EVERY, L_LEN))
    qlog[:, :LOG_COLS] = log[::QLOG_EVERY][:len(qlog)]
    qlog[:, L_Q + 4] = 0.3 * np.sin(w * qlog[:, L_T] * 1e-9)
    qlog[:, L_Q + 5] = -0.3 * np.sin(w * qlog[:, L_T] * 1e-9)
    return SimpleNamespace(exchanges=ex, log=log, qlog=qlog, dt_ns=dt_ns, fall=None,
                           read=SimpleNamespace(topics={'/gait/exchange_state': 1}))


def test_cycle_stability_reports_a_symmetric_gait_as_period_one(model, rng):
    """Through the report: the model's mirror, the cycle size from the recorded motion."""
    from vla_biped.analysis.report import cycle_stability

    D = np.diag(MIRROR)
    J = _contraction(rng, 0.8)
    t, X, sides = alternating_walk(rng, J_left=J, J_right=D @ J @ D, x_left=X_LEFT, x_right=MIRROR * X_LEFT,
                                   K=50, dev0=0.05)
    rep = _fake_replay(X, sides)
    st = cycle_stability(rep, model)
    assert st['cycle_size']['waist'] == pytest.approx(0.4 / np.sqrt(2), rel=1e-3)
    assert st['cycle_size']['stance_hip_dot'] == pytest.approx(0.3 * 2 * np.pi / 1.2 / np.sqrt(2), rel=1e-3)
    assert st['mirror'] == dict(zip(NAMES, MIRROR))
    assert st['symmetric'] is True and st['mirrored']['period'] == 1
    assert np.allclose(sorted(st['floquet']['moduli']), sorted(np.abs(np.linalg.eigvals(D @ J @ D @ J))),
                       atol=1e-6)
    assert st['max_multiplier_modulus'] < 1 and st['stable'] is True and st['transient_steps'] is not None
    # the same states without the waist's swing with the support side: asymmetric
    X2 = X.copy()
    X2[np.array(sides) == 'right', :2] *= -1
    st2 = cycle_stability(_fake_replay(X2, sides), model)
    assert st2['symmetric'] is False and st2['mirrored']['period'] == 2
    assert st2['asymmetry']['largest'] in ('waist', 'waist_dot')


def test_in_process_section_transient_is_the_bag_criterion(model, rng):
    """biped_control.cycle.section_transient (what a search asks of an in-process walk) gives
    the transient cycle_stability gives for the same states and logs (what biped analyze
    asks of the bag), and names the same failing coordinate where the states never settle."""
    from biped_control.cycle import ExchangeSample, section_transient
    from vla_biped.analysis.report import cycle_stability

    D = np.diag(MIRROR)
    J = _contraction(rng, 0.8)
    _t, X, sides = alternating_walk(rng, J_left=J, J_right=D @ J @ D, x_left=X_LEFT, x_right=MIRROR * X_LEFT,
                                    K=40, dev0=0.3)
    scatter = np.outer(0.1 * np.sin(1.3 * np.arange(len(X))), [0, 0, 0, 1.0, 0, 0])
    for XX in (X, X + scatter):       # settled; a swing hip that scatters by half its cycle size
        rep = _fake_replay(XX, sides)
        st = cycle_stability(rep, model)
        samples = [ExchangeSample(t_ns=x.t_ns, side=x.side, q=x.q, qd=x.qd) for x in rep.exchanges]
        sec = section_transient(exchanges=samples, log=rep.log, qlog=rep.qlog, dt_ns=rep.dt_ns)
        assert sec.steps == st['transient_steps']
        assert sec.time_s == st['transient_time_s']
        assert sec.settling.failing == st['failing_coordinate']
    assert st['transient_steps'] is None and st['failing_coordinate'] == 'swing_hip'
    # too few exchanges: no transient, and the reason says so
    sec = section_transient(exchanges=samples[:5], log=rep.log, qlog=rep.qlog, dt_ns=rep.dt_ns)
    assert sec.steps is None and 'fewer than 4 of each side' in sec.settling.message


def test_a_symmetric_gait_too_short_for_the_stride_map_gets_the_mirrored_headline(model, rng):
    """16 exchanges: 8 states per side, fewer than a 6-dimensional stride map needs (9), so no
    map per side; the mirrored step map over all 16 gives the multipliers, and the headline
    is its largest modulus squared (per stride), said so."""
    from vla_biped.analysis.report import cycle_stability

    D = np.diag(MIRROR)
    J = _contraction(rng, 0.8)
    _t, X, sides = alternating_walk(rng, J_left=J, J_right=D @ J @ D, x_left=X_LEFT, x_right=MIRROR * X_LEFT,
                                    K=16, dev0=0.02)
    st = cycle_stability(_fake_replay(X, sides), model)
    assert st['stride'] is None and st['symmetric'] is True
    mu = np.abs(np.linalg.eigvals(D @ J)).max()      # the mirrored step map is D J (stride: (D J)^2)
    assert st['floquet']['map'] == 'mirrored' and st['headline_map'] == 'mirrored'
    assert st['floquet']['max_modulus'] == pytest.approx(mu, abs=1e-6)
    assert st['max_multiplier_modulus'] == pytest.approx(mu ** 2, abs=1e-6) and st['stable'] is True
    # an asymmetric gait of the same length: no mirrored map, so no number
    X2 = X.copy()
    X2[np.array(sides) == 'right', :2] *= -1
    st2 = cycle_stability(_fake_replay(X2, sides), model)
    assert st2['floquet'] is None and st2['max_multiplier_modulus'] is None
