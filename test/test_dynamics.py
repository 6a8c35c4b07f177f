"""Dynamics of Eq. 15: the compiled kernel against the reference Newton-Euler and physics."""

import math

import numpy as np
import pytest

from biped_sim import newton_euler as ne
from biped_sim.dynamics import LOCK_POINT, LOCK_SLIP, LOCK_SURFACE, Dynamics
from biped_sim.energy import link_energies, mechanical_energy
from biped_sim.kinematics import forward_kinematics
from biped_sim.tree import PRISMATIC, REVOLUTE, KinematicTree, Root

from conftest import ALL_ROOTS, random_state


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_kernel_matches_reference(model, root, rng):
    t = model.tree(root)
    d = Dynamics(t)
    for _ in range(5):
        q, qd = random_state(rng)
        assert np.abs(d.mass_matrix(q=q) - ne.mass_matrix(t, q=q)).max() < 1e-9
        assert np.abs(d.bias(q=q, qd=qd) - ne.bias(t, q=q, qd=qd)).max() < 1e-9


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_mass_matrix_symmetric_positive_definite(model, root, rng):
    d = Dynamics(model.tree(root))
    for _ in range(20):
        q, _ = random_state(rng, q_scale=1.5)
        M = d.mass_matrix(q=q)
        assert np.abs(M - M.T).max() < 1e-12
        assert np.linalg.eigvalsh(M).min() > 0.0
        assert M[0, 0] == pytest.approx(64.2, abs=1e-12)  # the slip joint carries the whole body


def test_kinetic_energy_is_quadratic_form(tree, rng):
    d = Dynamics(tree)
    for _ in range(5):
        q, qd = random_state(rng)
        e = link_energies(tree, q=q, qd=qd)
        assert e.E_k + e.E_v == pytest.approx(0.5 * qd @ d.mass_matrix(q=q) @ qd, rel=1e-12)


def test_gravity_is_gradient_of_potential(tree, rng):
    d = Dynamics(tree)
    q, _ = random_state(rng)
    g = d.bias(q=q, qd=np.zeros(18))
    h = 1e-6
    num = np.array([(link_energies(tree, q=q + h * e, qd=np.zeros(18)).E_p
                     - link_energies(tree, q=q - h * e, qd=np.zeros(18)).E_p) / (2 * h) for e in np.eye(18)])
    assert np.abs(g - num).max() < 1e-6


@pytest.mark.parametrize("locked", [(), LOCK_SURFACE, LOCK_POINT, LOCK_SLIP], ids=str)
@pytest.mark.parametrize("backend", ["kernel", "reference"])
def test_forward_and_inverse_dynamics_are_inverses(tree, rng, locked, backend):
    d = Dynamics(tree, backend=backend)
    q, qd = random_state(rng)
    tau = rng.normal(size=18) * 20
    qdd = d.forward_dynamics(q=q, qd=qd, tau=tau, locked=locked)
    back = d.inverse_dynamics(q=q, qd=qd, qdd=qdd)
    free = [i for i in range(18) if ("y1", "q1")[min(i, 1)] not in locked or i > 1]
    assert np.abs(back[free] - tau[free]).max() < 1e-8
    for i in range(18):
        if i not in free:
            assert qdd[i] == 0.0


def test_passive_model_conserves_energy_over_five_seconds(tree):
    """No friction, no torque, every coordinate free: E_Q must not drift (RK4 at 2e-4 s).

    The start hangs the robot from its support toe (q1 = pi) with the free leg and the
    arms turned to hang as well, then perturbs every joint, so all 18 coordinates swing
    chaotically for 5 s (joint rates reach ~10^2 rad/s) without the body passing a
    singular collapse that no fixed step resolves.
    """
    d = Dynamics(tree)
    q = np.random.default_rng(5).normal(size=18) * 0.3
    q[[1, 5, 11, 14]] += math.pi
    qd = np.random.default_rng(6).normal(size=18) * 0.5
    E0 = mechanical_energy(tree, q=q, qd=qd)
    moved = np.zeros(18)
    qq, vv = q, qd
    for _ in range(10):
        r = d.step(q=qq, qd=vv, tau=np.zeros(18), dt=2e-4, friction=False, n_steps=2500)
        qq, vv = r.q, r.qd
        moved = np.maximum(moved, np.abs(qq - q))
        E = mechanical_energy(tree, q=qq, qd=vv)
        assert abs(E - E0) / abs(E0) < 1e-6
    assert (moved > 0.1).all()  # every coordinate really moved


def test_energy_balance_with_torque_and_friction(tree, rng):
    """E_input (Eq. 25) = change of E_Q + viscous loss, integrated with the state's stages."""
    d = Dynamics(tree)
    q = np.zeros(18)
    q[[1, 5, 11, 14]] = math.pi
    qd = rng.normal(size=18) * 0.3
    tau = rng.normal(size=18) * 5
    E0 = mechanical_energy(tree, q=q, qd=qd)
    r = d.step(q=q, qd=qd, tau=tau, dt=2e-4, n_steps=5000)
    E1 = mechanical_energy(tree, q=r.q, qd=r.qd)
    assert r.viscous_loss > 1.0 and abs(r.input_energy) > 1.0
    assert r.input_energy == pytest.approx(E1 - E0 + r.viscous_loss, abs=1e-6 * abs(r.input_energy) + 1e-9)


def _tiny_tree(jtype, axis, p_hat, mass, com, inertia, g=9.81):
    n = len(jtype)
    ro = lambda a, dt=float: np.array(a, dtype=dt)
    return KinematicTree(
        root=Root(), parent=ro(list(range(-1, n - 1)), np.int64), jtype=ro(jtype, np.int64),
        axis=ro(axis), p_hat=ro(p_hat), mass=ro(mass), com=ro(com), inertia=ro(inertia),
        damping=np.zeros(n), sign=np.ones(n), body_names=tuple(f"b{i}" for i in range(n)),
        joint_names=tuple(f"j{i}" for i in range(n)), points={}, W_p_root0=np.zeros(3), gravity=g)


def test_free_fall_matches_closed_form():
    """A body on a vertical prismatic joint falls z = z0 + v0 t - g t^2 / 2 (RK4 is exact here)."""
    t = _tiny_tree([PRISMATIC], [[0, 0, 1]], [[0, 0, 0]], [2.5], [[0.1, 0.0, 0.3]], [np.eye(3) * 0.01])
    d = Dynamics(t)
    r = d.step(q=[1.0], qd=[0.5], tau=[0.0], dt=2e-4, n_steps=5000)
    T = 1.0
    assert r.q[0] == pytest.approx(1.0 + 0.5 * T - 0.5 * 9.81 * T ** 2, abs=1e-10)
    assert r.qd[0] == pytest.approx(0.5 - 9.81 * T, abs=1e-10)


def _ellipk(k):
    a, b = 1.0, math.sqrt(1 - k * k)
    for _ in range(40):
        a, b = (a + b) / 2, math.sqrt(a * b)
    return math.pi / (2 * a)


def test_physical_pendulum_period_matches_closed_form():
    """A rod hanging from a revolute x joint swings with T = 4 sqrt(I_o / (m g l_c)) K(sin(theta0 / 2))."""
    m, L = 3.0, 0.8
    Ic = m * L ** 2 / 12
    t = _tiny_tree([REVOLUTE], [[1, 0, 0]], [[0, 0, 0]], [m], [[0, 0, -L / 2]], [np.diag([Ic, Ic, 1e-4])])
    d = Dynamics(t)
    th0 = 1.2
    Io = Ic + m * (L / 2) ** 2
    T_exact = 4 * math.sqrt(Io / (m * 9.81 * L / 2)) * _ellipk(math.sin(th0 / 2))
    dt = 2e-4
    q, qd, tt = np.array([th0]), np.array([0.0]), 0.0
    crossings = []
    while tt < 2.2 * T_exact:
        r = d.step(q=q, qd=qd, tau=[0.0], dt=dt)
        if qd[0] < 0.0 <= r.qd[0] or qd[0] > 0.0 >= r.qd[0]:
            # velocity zero = turning point; linear interpolation inside the step
            crossings.append(tt + dt * qd[0] / (qd[0] - r.qd[0]))
        q, qd, tt = r.q, r.qd, tt + dt
    # turning points every half period
    halves = np.diff(crossings)
    assert len(halves) >= 3
    assert np.allclose(2 * halves, T_exact, rtol=1e-5)


def test_locked_coordinates_do_not_move(tree, rng):
    d = Dynamics(tree)
    q, qd = random_state(rng, q_scale=0.1, qd_scale=0.1)
    qd[:2] = 0.0
    r = d.step(q=q, qd=qd, tau=np.zeros(18), dt=2e-4, locked=LOCK_SURFACE, n_steps=100)
    assert r.q[0] == q[0] and r.q[1] == q[1]
    assert not np.allclose(r.q[2:], q[2:])


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_compiled_link_energies_are_the_readable_ones(model, root, rng):
    """The plant's books and /energy take the compiled energies (biped_sim.energy.
    link_energies_packed): every link's E_p, E_k, E_v as the numpy form gives them."""
    from biped_sim import kernel as K
    from biped_sim.energy import link_energies_packed
    tree = model.tree(root)
    kt = K.pack(tree)
    for _ in range(5):
        q, qd = random_state(rng)
        W = rng.normal(size=3)
        a = link_energies(tree, q=q, qd=qd, W_p_root=W)
        b = link_energies_packed(kt, q=q, qd=qd, W_p_root=W)
        for x, y in ((a.E_p_links, b.E_p_links), (a.E_k_links, b.E_k_links), (a.E_v_links, b.E_v_links)):
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12)
        assert b.E_Q == pytest.approx(a.E_Q, rel=1e-13)
