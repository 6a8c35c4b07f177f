"""The contact step's mass matrix (composite rigid bodies in world axes, biped_sim.crba) and
its tree-sparse factor (biped_sim.ltl) against the kernel's body-frame M, the readable
Newton-Euler reference and a dense solve, for every root and every free set a mode uses."""

import numpy as np
import pytest

from biped_sim import kernel as K
from biped_sim import newton_euler as ne
from biped_sim.contact.frames import world_frames
from biped_sim.crba import mass_matrix_world
from biped_sim import ltl as LTL
from biped_sim import ltl_codegen
from biped_sim.ltl import ltl, ltl_solve

from conftest import ALL_ROOTS, random_state

# the free sets of the contact modes (biped_sim.contact.layout.free_set): surface contact,
# point contact, a slipping flat support, a slipping point support
FREE_SETS = {"surface": list(range(2, 18)), "point": list(range(1, 18)),
             "slip": [0] + list(range(2, 18)), "slip_point": list(range(18))}


def _world_M(kt, ws, q):
    n = q.shape[0]
    WR, Wp = np.zeros((n, 3, 3)), np.zeros((n, 3))
    K._joint_transforms(kt, q, ws.R, ws.ph)
    world_frames(kt, ws, WR, Wp)
    mass_matrix_world(kt, WR, Wp, ws)
    return ws.M.copy(), ws.ar.copy()


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_world_mass_matrix_is_the_kernels_and_the_references(model, root, rng):
    tree = model.tree(root)
    kt, ws = K.pack(tree), K.workspace(tree.n)
    for _ in range(10):
        q, _qd = random_state(rng)
        M, ar = _world_M(kt, ws, q)
        M_body = K.mass_matrix_k(kt, q, ws)
        ar_body = ws.ar.copy()
        scale = np.abs(M_body).max()
        assert np.abs(M - M_body).max() <= 1e-13 * scale
        assert np.abs(ar - ar_body).max() <= 1e-12 * np.abs(ar_body).max()
        np.testing.assert_allclose(M, ne.mass_matrix(tree, q=q), rtol=0, atol=1e-9 * scale)
        assert np.array_equal(M, M.T)
        # entries between branches (the free leg and the arms, say) are exactly zero
        par = tree.parent

        def anc(i):
            out = set()
            while i >= 0:
                out.add(int(i))
                i = par[i]
            return out
        for i in range(tree.n):
            for j in range(tree.n):
                if j not in anc(i) and i not in anc(j):
                    assert M[i, j] == 0.0


def test_one_workspace_through_other_trees_gives_each_trees_mass_matrix(model, rng):
    """M's entries between branches are cleared only when a workspace's M was last cleared
    for a tree of other branches (ws.Mpar), not at every solve: one workspace taken through
    every root in turn (as re-rooting does; the roots share one parent array in tree order)
    and through a tree whose arms hang from another body, with the body-frame M of another
    tree written into it in between, gives every tree's M bit for bit as a fresh workspace."""
    import dataclasses
    trees = [model.tree(root) for root in ALL_ROOTS]
    assert all(np.array_equal(t.parent, trees[0].parent) for t in trees)
    par = trees[0].parent.copy()
    par[-1] = 4                                 # the last arm on the pelvis: other branches
    trees.insert(2, dataclasses.replace(trees[0], parent=par))
    n = trees[0].n
    ws = K.workspace(n)
    prev = None
    stale_entries = 0          # entries the previous tree wrote that are this tree's zeros
    for rep in range(2):
        for k, tree in enumerate(trees):
            kt = K.pack(tree)
            q, _qd = random_state(rng)
            M_shared, _ = _world_M(kt, ws, q)
            M_fresh, _ = _world_M(kt, K.workspace(n), q)
            assert np.array_equal(M_shared, M_fresh)
            if prev is not None:
                stale_entries += int(np.count_nonzero((prev != 0.0) & (M_fresh == 0.0)))
            prev = M_shared
            if rep == 1:
                K.mass_matrix_k(K.pack(trees[(k + 1) % len(trees)]), q, ws)
                prev = ws.M.copy()
    # a workspace that kept its last tree's entries would have failed above
    assert stale_entries > 0


def test_world_mass_matrix_of_links_off_their_principal_axes(tree, rng):
    """The model's links have diagonal inertias (principal axes: KTree.principal, the short
    form of R I); a tree whose inertias are not diagonal takes the full product, and both
    give the kernel's M; on the model the two forms are the same matrix bit for bit."""
    import dataclasses
    kt = K.pack(tree)
    assert kt.principal
    q, _qd = random_state(rng)
    ws = K.workspace(tree.n)
    M_short, _ = _world_M(kt, ws, q)
    M_full, _ = _world_M(kt._replace(principal=False), ws, q)
    assert np.array_equal(M_short, M_full)
    # the same links turned off their principal axes
    c, s_ = np.cos(0.7), np.sin(0.7)
    Rx = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]])
    tilted = dataclasses.replace(tree, inertia=np.einsum("ij,njk,lk->nil", Rx, tree.inertia, Rx))
    kt2 = K.pack(tilted)
    assert not kt2.principal
    ws2 = K.workspace(tree.n)
    M2, _ = _world_M(kt2, ws2, q)
    M2_body = K.mass_matrix_k(kt2, q, ws2)
    assert np.abs(M2 - M2_body).max() <= 1e-13 * np.abs(M2_body).max()
    assert np.abs(M2 - M_short).max() > 1e-6          # the tilt changed M: the full form ran


def test_support_row_ar_is_the_vertical_ground_force_per_acceleration(tree, rng):
    """At rest (q_dot = 0, no gravity) the ground's vertical force is the rate of the robot's
    vertical momentum, sum of m_i J_ci,z q_ddot: ar must be sum of m_i J_ci,z, here by a
    central difference of the centres of mass."""
    from biped_sim.kinematics import forward_kinematics
    kt, ws = K.pack(tree), K.workspace(tree.n)
    q, _ = random_state(rng)
    _, ar = _world_M(kt, ws, q)
    h = 1e-6
    for j in range(tree.n):
        e = np.zeros(tree.n)
        e[j] = h
        a = forward_kinematics(tree, q=q + e).W_com
        b = forward_kinematics(tree, q=q - e).W_com
        want = sum(tree.mass[i] * (a[i, 2] - b[i, 2]) / (2 * h) for i in range(tree.n))
        assert ar[j] == pytest.approx(want, rel=1e-7, abs=1e-7)


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
@pytest.mark.parametrize("free_name", sorted(FREE_SETS))
def test_ltl_factor_solves_like_a_dense_solve(model, root, free_name, rng):
    tree = model.tree(root)
    kt, ws = K.pack(tree), K.workspace(tree.n)
    free = np.array(FREE_SETS[free_name], dtype=np.int64)
    for _ in range(5):
        q, _qd = random_state(rng)
        M, _ = _world_M(kt, ws, q)
        assert ltl(kt, M, free, ws)
        k = free.shape[0]
        L = np.zeros((k, k))
        lp = np.zeros(tree.n, dtype=np.int64)
        LTL._local_parents(kt.parent, free, lp, np.zeros(tree.n, dtype=np.int64))
        for a in range(k):       # the factor's entries on each ancestor chain
            b = a
            while b >= 0:
                L[a, b] = ws.L[a, b]
                b = lp[b]
        Mff = M[np.ix_(free, free)]
        np.testing.assert_allclose(L.T @ L, Mff, rtol=0, atol=1e-12 * np.abs(Mff).max())
        b = rng.normal(size=tree.n)
        out = np.full(tree.n, np.nan)
        ltl_solve(ws, free, b, out)
        want = np.zeros(tree.n)
        want[free] = np.linalg.solve(Mff, b[free])
        np.testing.assert_allclose(out, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_unrolled_ltl_is_the_loops_bit_for_bit(model, root, rng):
    """The written-out factor and solves (biped_sim.ltl_unrolled) serve the free sets of
    point contact, surface contact and a slipping point support; a slipping flat support
    takes the loops.  Where unrolled, the factor and every solution are the loops' exactly."""
    tree = model.tree(root)
    kt, ws, ws2 = K.pack(tree), K.workspace(tree.n), K.workspace(tree.n)
    expect = {"point": LTL.LV_POINT, "surface": LTL.LV_SURFACE, "slip_point": LTL.LV_SLIP_POINT,
              "slip": LTL.LV_LOOPS}
    for name, want_v in expect.items():
        free = np.array(FREE_SETS[name], dtype=np.int64)
        k = free.shape[0]
        for _ in range(3):
            q, _qd = random_state(rng)
            M, _ = _world_M(kt, ws, q)
            assert ltl(kt, M, free, ws)
            assert ws.lv[0] == want_v
            assert LTL.ltl_loops(kt, M, free, ws2)
            assert ws2.lv[0] == LTL.LV_LOOPS
            for a in range(k):
                b = a
                while b >= 0:
                    assert ws.L[a, b] == ws2.L[a, b]
                    b = ws2.lp[b]
            b = rng.normal(size=tree.n)
            out, out2 = np.full(tree.n, np.nan), np.full(tree.n, np.nan)
            ltl_solve(ws, free, b, out)
            LTL.ltl_solve_loops(ws2, free, b, out2)
            assert np.array_equal(out, out2)


def test_unrolled_module_is_what_the_generator_writes(tree):
    """biped_sim/ltl_unrolled.py is generated (python -m biped_sim.ltl_codegen) for this tree."""
    assert ltl_codegen.TARGET.read_text() == ltl_codegen.generate(list(tree.parent))


def test_other_topologies_take_the_loops():
    """A tree whose parents are not the generated ones never meets the unrolled code."""
    parent = np.array([-1, 0, 1, 1], dtype=np.int64)
    assert LTL._variant(parent, np.arange(1, 4)) == LTL.LV_LOOPS
    std = np.array(LTL._PARENT)
    assert LTL._variant(std, np.arange(1, 18)) == LTL.LV_POINT
    std[5] = 3
    assert LTL._variant(std, np.arange(1, 18)) == LTL.LV_LOOPS


def test_ltl_refuses_a_matrix_that_is_not_positive_definite(tree, rng):
    kt, ws = K.pack(tree), K.workspace(tree.n)
    q, _ = random_state(rng)
    M, _ = _world_M(kt, ws, q)
    free = np.arange(2, tree.n)
    bad = M.copy()
    bad[17, 17] = -1.0          # a leaf: the factor meets it first
    assert not ltl(kt, bad, free, ws)
    bad = M.copy()
    bad[2, 2] = 0.0             # the first free coordinate: met last, after every update
    assert not ltl(kt, bad, free, ws)
    for first in (0, 1, 2):     # the unrolled variants and the loops alike
        f = np.arange(first, tree.n)
        bad = M.copy()
        bad[17, 17] = -1.0
        assert not ltl(kt, bad, f, ws)
        assert not LTL.ltl_loops(kt, bad, f, ws)


@pytest.mark.parametrize("root", ALL_ROOTS, ids=str)
def test_world_newton_euler_is_the_kernels_bias_and_point_accelerations(model, root, rng):
    """bias_world (h + g in world axes, after mass_matrix_world) against the kernel's
    body-frame recursion: the same h + g, the same root force row f0z, and the same body
    accelerations rotated into world axes (what point_bias_acc builds J_dot q_dot from)."""
    from biped_sim.contact.frames import point_bias_acc
    from biped_sim.rnea import bias_world
    tree = model.tree(root)
    kt, ws = K.pack(tree), K.workspace(tree.n)
    n = tree.n
    for _ in range(10):
        q, qd = random_state(rng)
        WR, Wp = np.zeros((n, 3, 3)), np.zeros((n, 3))
        K._joint_transforms(kt, q, ws.R, ws.ph)
        world_frames(kt, ws, WR, Wp)
        K._bias(kt, q, qd, 1.0, ws)
        b_body = ws.b.copy()
        w_body, wd_body, a_body, f0_body = ws.w.copy(), ws.wd.copy(), ws.a.copy(), ws.f[0].copy()
        mass_matrix_world(kt, WR, Wp, ws)
        bias_world(kt, q, qd, WR, Wp, ws)
        np.testing.assert_allclose(ws.b, b_body, rtol=0, atol=1e-11 * np.abs(b_body).max())
        np.testing.assert_allclose(ws.b, ne.bias(tree, q=q, qd=qd), rtol=0, atol=1e-9 * np.abs(b_body).max())
        assert ws.f[0, 2] == pytest.approx(f0_body[2], rel=1e-12, abs=1e-9)
        for i in range(n):
            np.testing.assert_allclose(ws.w[i], WR[i] @ w_body[i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(ws.wd[i], WR[i] @ wd_body[i], rtol=0, atol=1e-10)
            np.testing.assert_allclose(ws.a[i], WR[i] @ a_body[i], rtol=0, atol=1e-10)
        # a sole point's J_dot q_dot against a central difference of its Jacobian along q_dot
        from biped_sim.kinematics import body_point_jacobian
        b, off = tree.point("free_toe")
        h = 1e-6
        Jp = body_point_jacobian(tree, q=q + h * qd, body=b, B_offset=off)
        Jm = body_point_jacobian(tree, q=q - h * qd, body=b, B_offset=off)
        want = (Jp - Jm) / (2 * h) @ qd
        for comp in range(3):
            got = point_bias_acc(kt, ws, WR, b, np.asarray(off, dtype=float), comp)
            assert got == pytest.approx(want[comp], rel=1e-6, abs=1e-6)
