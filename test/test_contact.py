"""Hybrid contact physics against closed forms (issue: hybrid contact dynamics).

Scenario tests drive the compiled contact kernel (biped_sim.contact) directly on small
trees whose answers are known, and the full humanoid plant where the question is
about the humanoid (fall, penetration, friction cone, energy books, re-rooting).
"""

import math

import numpy as np
import pytest

from biped_sim import contact as C
from biped_sim import kernel as K
from biped_sim.energy import link_energies
from biped_sim.kinematics import forward_kinematics, velocities
from biped_sim.plant import Plant
from biped_sim.reroot import reroot, reroot_k
from biped_sim.tree import PRISMATIC, REVOLUTE, KinematicTree, Root

G = 9.81


def _tree(jtype, axis, p_hat, mass, com, inertia, parent=None):
    n = len(jtype)
    ro = lambda a, dt=float: np.array(a, dtype=dt)
    return KinematicTree(
        root=Root(), parent=ro(parent if parent is not None else list(range(-1, n - 1)), np.int64),
        jtype=ro(jtype, np.int64), axis=ro(axis), p_hat=ro(p_hat), mass=ro(mass), com=ro(com),
        inertia=ro(inertia), damping=np.zeros(n), sign=np.ones(n), body_names=tuple(f"b{i}" for i in range(n)),
        joint_names=tuple(f"j{i}" for i in range(n)), points={}, W_p_root0=np.zeros(3), gravity=G)


def _geo(foot_body, pts_free, *, mu_s=1.0, mu_k=0.7, foot_len=0.26, pivot_is_toe=True, sup_body=1,
         pts_sup=((0.0, 0.0, 0.0), (0.0, -0.26, 0.0))):
    return C.Geo(
        foot_body=np.int64(foot_body), sup_body=np.int64(sup_body), pts_free=np.array(pts_free, dtype=float),
        pts_sup=np.array(pts_sup, dtype=float), foot_len=float(foot_len), pivot_is_toe=pivot_is_toe,
        mu_s=mu_s, mu_k=mu_k, alpha=50.0, n_stops=np.int64(0), stop_idx=np.zeros(C.MAX_STOPS, dtype=np.int64),
        stop_lim=np.zeros(C.MAX_STOPS), stop_sign=np.ones(C.MAX_STOPS), check_body=np.zeros(0, dtype=np.int64),
        check_off=np.zeros((0, 3)), head_body=np.int64(foot_body), head_off=np.array([0.0, 0.0, 10.0]),
        fall_head_z=-1e9, need_airborne=False, clearance=0.005, stop_k=0.0, stop_c=0.0)


class KernelRun:
    """Drive contact.advance on a small tree."""

    def __init__(self, tree, geo, mode):
        self.tree, self.geo = tree, geo
        self.kt = K.pack(tree)
        self.sc = C.scratch(tree.n)
        self.mode = np.zeros(C.MODE_LEN, dtype=np.int64)
        for k, v in mode.items():
            self.mode[k] = v
        self.fs = np.zeros(C.FS_LEN)
        self.books = np.zeros(C.B_LEN)
        self.forces = self.sc.forces_out
        self.events = []

    def step(self, q, qd, tau, dt=2e-4):
        """One call of contact.advance on the state (q, qd) the test owns (advanced in place)."""
        sc = self.sc
        sc.evn[0] = 0
        hs = C.HybridState(q=q, qd=qd, mode=self.mode, fs=self.fs, books=self.books)
        code, used = C.advance(self.kt, self.geo, hs, np.asarray(tau, dtype=float), dt, sc)
        self.events += [(C.EVENT_NAMES[int(sc.ev[i, 0])], sc.ev[i, 2]) for i in range(sc.evn[0])]
        return code, used


def _block():
    """A 2 kg block (foot) on the floor: slider y1 -> pivot q1 at its toe -> block."""
    m = 2.0
    return _tree([PRISMATIC, REVOLUTE], [[0, 1, 0], [1, 0, 0]], [[0, 0, 0], [0, 0, 0]], [0.0, m],
                 [[0, 0, 0], [0, -0.13, 0.035]], [np.zeros((3, 3)), np.diag([0.02, 0.01, 0.02])]), m


def test_block_stays_below_static_friction_and_slides_above():
    tree, m = _block()
    geo = _geo(1, [[0, 0, 10.0], [0, -0.26, 10.0]])  # no free foot: points far above the floor
    # below mu_s N: sticks, the friction force balances the push exactly
    run = KernelRun(tree, geo, {})
    q, qd = np.zeros(2), np.zeros(2)
    push = 0.95 * 1.0 * m * G
    for _ in range(100):
        code, _ = run.step(q, qd, [push, 0.0])
        assert code == C.R_DONE
    assert q[0] == 0.0 and run.mode[C.M_Y1] == 0
    assert run.forces[C.F_FSUP] == pytest.approx(-push, rel=1e-9)   # the floor holds the block back
    # above mu_s N: slips at (F - mu_k N) / m, decided from the force, not from time
    push = 1.05 * m * G
    q, qd = np.zeros(2), np.zeros(2)
    run = KernelRun(tree, geo, {})
    T = 0.2
    for _ in range(int(T / 2e-4)):
        run.step(q, qd, [push, 0.0])
    assert run.mode[C.M_Y1] == 1 and run.mode[C.M_SS] == 1
    a = (push - 0.7 * m * G) / m
    assert qd[0] == pytest.approx(a * T, rel=1e-9)
    assert q[0] == pytest.approx(0.5 * a * T ** 2, rel=1e-9)


def test_sliding_block_decelerates_at_mu_k_g_and_sticks():
    tree, m = _block()
    geo = _geo(1, [[0, 0, 10.0], [0, -0.26, 10.0]])
    run = KernelRun(tree, geo, {C.M_Y1: 1, C.M_SS: 1})
    v0 = 1.5
    q, qd = np.zeros(2), np.array([v0, 0.0])
    E0 = 0.5 * m * v0 ** 2
    t_stop = v0 / (0.7 * G)                 # the slip reversal event must come at this time
    for _ in range(int(0.1 / 2e-4)):
        run.step(q, qd, [0.0, 0.0])
    assert qd[0] == pytest.approx(v0 - 0.7 * G * 0.1, rel=1e-10)
    while run.mode[C.M_Y1] == 1:
        run.step(q, qd, [0.0, 0.0])
    assert q[0] == pytest.approx(v0 ** 2 / (2 * 0.7 * G), rel=1e-9)   # stopping distance
    assert qd[0] == 0.0
    t_event = [t for k, t in run.events if k == "support_stick"]
    assert len(t_event) == 1
    steps_before = int(t_stop / 2e-4)
    assert t_event[0] == pytest.approx(t_stop - steps_before * 2e-4, abs=1e-9)  # located inside its step
    # the energy went into floor friction
    assert run.books[C.B_FRIC] == pytest.approx(E0, rel=1e-9)


def _dropped_rod():
    """A 3 kg rod free in the sagittal plane (y, z, pitch) with a heel point 0.4 m from its COM."""
    m, L = 3.0, 0.8
    Ic = m * L ** 2 / 12
    tree = _tree([PRISMATIC, PRISMATIC, REVOLUTE], [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
                 [[0, 0, 0], [0, 0, 0], [0, 0, 0]], [0.0, 0.0, m], [[0, 0, 0], [0, 0, 0], [0, 0, 0]],
                 [np.zeros((3, 3)), np.zeros((3, 3)), np.diag([Ic, Ic, 1e-3])])
    return tree, m, L, Ic


def test_plastic_heel_impact_energy_and_angular_momentum():
    tree, m, L, Ic = _dropped_rod()
    # the rod's lower end is its "heel"; the upper end a "toe" far from the floor
    geo = _geo(2, [[0, 0, 10.0], [0, 0, -L / 2]])
    # all coordinates free (slip sign 0: no support friction, the support carries nothing)
    run = KernelRun(tree, geo, {C.M_Y1: 1, C.M_Q1: 1, C.M_SS: 0})
    th = 0.5
    z0 = (L / 2) * math.cos(th) + 0.02
    q = np.array([0.0, z0, th])            # tilted: the heel hits first
    qd = np.array([0.4, -2.0, 1.5])
    pre = None
    for _ in range(2000):
        q_prev, qd_prev = q.copy(), qd.copy()
        code, _ = run.step(q, qd, [0.0, 0.0, 0.0])
        if any(k == "touchdown" for k, _ in run.events):
            pre = (q_prev, qd_prev)
            break
    assert pre is not None
    # state at the impact instant: integrate the pre-step state freely to the heel height 0
    # (ballistic: closed form), then compare with the kernel's impulse result
    t_hit = [t for k, t in run.events if k == "touchdown"][0]
    yq, zq, thq = pre[0]
    vy, vz, w = pre[1]
    y_i, z_i, th_i = yq + vy * t_hit, zq + vz * t_hit - 0.5 * G * t_hit ** 2, thq + w * t_hit
    vz_i = vz - G * t_hit
    heel = np.array([y_i + (L / 2) * math.sin(th_i), z_i - (L / 2) * math.cos(th_i)])
    assert heel[1] == pytest.approx(0.0, abs=1e-9)
    # angular momentum about the impact point is conserved; the rod then pivots on the heel
    r = np.array([y_i, z_i]) - heel
    Lmom = Ic * w + m * (r[0] * vz_i - r[1] * vy)
    I_P = Ic + m * (L / 2) ** 2
    w_plus = Lmom / I_P
    KE_minus = 0.5 * m * (vy ** 2 + vz_i ** 2) + 0.5 * Ic * w ** 2
    KE_plus = 0.5 * I_P * w_plus ** 2
    # the kernel's impact loss equals the closed form, the remaining step included nothing else
    assert run.books[C.B_IMPACT] == pytest.approx(KE_minus - KE_plus, rel=1e-6)
    assert run.mode[C.M_CH] == 1 and run.mode[C.M_FT] == C.STICK


@pytest.fixture(scope="module")
def standing_fall(model):
    """The humanoid standing with zero torque: it must fall, and the fall must be reported."""
    p = Plant(model)
    tau = np.zeros(18)
    lowest = []
    cone = []
    impact_books = []
    while p.fallen is None and p.t < 5.0:
        p.step(tau=tau)
        impact_books.append(p.books.impact + p.books.stop_impact)
        z = [p.point(f"{s}_{pt}")[2] for s in ("left", "right") for pt in ("toe", "heel")]
        lowest.append(min(z))
        gm, F = p.gait_mode(), p.contact_forces()
        if gm.support_slip == "stick":
            cone.append(abs(F["support_tangential"]) - model.config.mu_static * F["support_normal"])
        if gm.free_contact != "air" and gm.free_slip == "stick":
            cone.append(abs(F["free_toe_tangential"] + F["free_heel_tangential"])
                        - model.config.mu_static * (F["free_toe_normal"] + F["free_heel_normal"]))
    p.impact_books = np.array(impact_books)
    return p, np.array(lowest), np.array(cone)


def test_every_impact_dissipates(standing_fall):
    """Plastic impacts (with friction-limited, non-reversing tangential impulses) never
    create energy: the impact loss only grows."""
    p, _, _ = standing_fall
    assert p.books.impact > 0.0
    assert np.diff(p.impact_books).min() >= -1e-9


def test_standing_without_torque_falls_and_is_reported(standing_fall):
    p, _, _ = standing_fall
    assert p.fallen is not None
    assert p.fallen.t_ns < 5_000_000_000
    assert p.events[-1].kind == "fall"
    assert p.point("head_top")[2] < 1.2


def test_no_sole_point_sinks(standing_fall):
    _, lowest, _ = standing_fall
    assert lowest.min() > -1e-6


def test_sticking_forces_inside_friction_cone(standing_fall):
    _, _, cone = standing_fall
    assert len(cone) > 100
    assert cone.max() <= 1e-6


def test_energy_books_close_with_contacts_and_impacts(standing_fall):
    p, _, _ = standing_fall
    b = p.books
    assert b.impact > 0.0 and b.viscous > 0.0
    residual = b.input - (p.mechanical_energy() - p.E_Q0) - b.losses()
    assert abs(residual) < 1e-6 * max(1.0, abs(p.E_Q0 - p.mechanical_energy()))


def test_energy_books_close_with_input_torque(model, rng):
    p = Plant(model)
    tau = np.zeros(18)
    tau[2:] = rng.normal(size=16) * 3.0
    while p.fallen is None and p.t < 1.0:
        p.step(tau=tau)
    b = p.books
    assert abs(b.input) > 1.0
    residual = b.input - (p.mechanical_energy() - p.E_Q0) - b.losses()
    assert abs(residual) < 1e-3 * abs(b.input)


@pytest.mark.parametrize("new", [Root("right", "toe"), Root("right", "heel"), Root("left", "heel")], ids=str)
def test_reroot_preserves_poses_velocities_and_energy(model, rng, new):
    """Poses carry over exactly; so do the angular velocities and every velocity but the
    vertical velocity of the new pivot, which a tree rooted at a floor contact cannot carry
    (``lost_pivot_vz``): every link's COM velocity drops by exactly (0, 0, vz), so the
    rotational energy is kept and the translational one becomes sum m/2 |v - vz e_z|^2.
    The seeded states have the new pivot moving (|vz| of order 1 m/s), so the lost term is
    exercised, not skipped."""
    old = model.tree(side="left", pivot="toe")
    nt = model.tree(new)
    q = rng.normal(size=18) * 0.4
    qd = rng.normal(size=18)
    W_p_root = np.array([-0.135, 0.3, 0.0])
    rr = reroot(old, nt, q=q, qd=qd, W_p_root=W_p_root)
    vz = rr.lost_pivot_vz
    assert abs(vz) > 0.1
    fa = forward_kinematics(old, q=q, W_p_root=W_p_root)
    fb = forward_kinematics(nt, q=rr.q, W_p_root=rr.W_p_root)
    va = velocities(old, q=q, qd=qd, frames=fa)
    vb = velocities(nt, q=rr.q, qd=rr.qd, frames=fb)
    lost = np.array([0.0, 0.0, vz])
    v_kept = np.zeros((18, 3))
    for i in range(1, 18):
        j = nt.body_names.index(old.body_names[i])
        assert np.abs(fa.W_com[i] - fb.W_com[j]).max() < 1e-12
        assert np.abs(fa.W_R[i] - fb.W_R[j]).max() < 1e-12
        assert np.abs(va.W_omega[i] - vb.W_omega[j]).max() < 1e-12
        assert np.abs((va.W_v_com[i] - lost) - vb.W_v_com[j]).max() < 1e-12
        v_kept[i] = va.W_v_com[i] - lost
    ea = link_energies(old, q=q, qd=qd, W_p_root=W_p_root)
    eb = link_energies(nt, q=rr.q, qd=rr.qd, W_p_root=rr.W_p_root)
    assert eb.E_k == pytest.approx(ea.E_k, rel=1e-13)
    assert eb.E_v == pytest.approx(0.5 * float(np.sum(old.mass * np.einsum("ni,ni->n", v_kept, v_kept))), rel=1e-13)
    assert eb.E_p == pytest.approx(ea.E_p, rel=1e-13, abs=1e-12)


def test_compiled_reroot_is_the_readable_one(model, rng):
    """The plant's reroot_k (from the step's compiled frames) gives reroot's state to
    rounding, for every pair of roots (exchanges and repivots)."""
    roots = [Root(s, p) for s in ("left", "right") for p in ("toe", "heel")]
    for a in roots:
        old = model.tree(a)
        kt, ws, cw = K.pack(old), K.workspace(old.n), C.cworkspace(old.n)
        for b in roots:
            new = model.tree(b)
            for _ in range(3):
                q, qd = rng.normal(size=18) * 0.4, rng.normal(size=18)
                W_p_root = rng.normal(size=3)
                C.frames_at(kt, q, ws, cw)
                r1 = reroot(old, new, q=q, qd=qd, W_p_root=W_p_root)
                r2 = reroot_k(old, new, kt=kt, q=q, qd=qd, W_p_root=W_p_root, WR=cw.WR, Wp=cw.Wp)
                for x, y in ((r1.q, r2.q), (r1.qd, r2.qd), (r1.W_p_root, r2.W_p_root)):
                    np.testing.assert_allclose(y, x, rtol=0, atol=1e-13)
                assert r2.lost_pivot_vz == pytest.approx(r1.lost_pivot_vz, abs=1e-13)


def test_reroot_with_sticking_pivot_is_exact(model, rng):
    """With the new pivot at rest (a sticking contact) nothing is lost."""
    old = model.tree(side="left", pivot="toe")
    nt = model.tree(side="right", pivot="heel")
    q = rng.normal(size=18) * 0.3
    qd = rng.normal(size=18)
    # choose qd so that the right heel has zero velocity: project out its Jacobian rows
    from biped_sim.kinematics import point_jacobian
    J = point_jacobian(old, q=q, point="right_heel")[[1, 2]]
    qd = qd - J.T @ np.linalg.solve(J @ J.T, J @ qd)
    rr = reroot(old, nt, q=q, qd=qd, W_p_root=np.zeros(3))
    assert abs(rr.lost_pivot_vz) < 1e-12 and abs(rr.qd[0]) < 1e-12
    va = velocities(old, q=q, qd=qd)
    vb = velocities(nt, q=rr.q, qd=rr.qd)
    for i in range(1, 18):
        j = nt.body_names.index(old.body_names[i])
        assert np.abs(va.W_v_com[i] - vb.W_v_com[j]).max() < 1e-12
