"""The nodes' one-call periods (vla_biped.nodes.plant_period, controller_period) against the
Python chains they replace: the same numbers bit for bit."""

import numpy as np
import pytest

from biped_control.core import ControllerCore
from biped_control.params import control_params
from biped_sim import contact as C
from biped_sim import kernel as K
from biped_sim.log import L_LEN, log_step
from biped_sim.plant import Plant
from vla_biped.nodes import topics as T
from vla_biped.nodes.controller_period import ControllerArgs, controller_period
from vla_biped.nodes.plant_node import TreeInfo, state_coordinates
from vla_biped.nodes.plant_period import period_args, plant_period

NJ = len(T.JOINT_NAMES)
NS = len(T.STATE_JOINT_NAMES)


def _period_args(pl, info, ws, WR, Wp, log, log_n, fields):
    return period_args(pl, info, ws=ws, WR=WR, Wp=Wp, log=log, log_n=log_n, fields=fields)


def _twin_plants(model, cap: int = 4200):
    """The seeded scenario's generator, two plants at the start and a log each (cap rows)."""
    logs = [np.zeros((cap, L_LEN)) for _ in range(2)]
    counts = [np.zeros(1, dtype=np.int64) for _ in range(2)]
    return np.random.default_rng(7), Plant(model), Plant(model), cap, logs, counts


def test_plant_period_is_the_python_period_bit_for_bit(model):
    """Seeded random commands until the robot falls (0.81 s: an exchange, repivots,
    slips, touchdowns on the way): every log row, state, event and book of plant_period +
    Plant.finish_advance equal Plant.step's, and the /joint_states fields it leaves equal the
    node's numpy formula."""
    rng, a_pl, b_pl, cap, logs, counts = _twin_plants(model)
    n = a_pl.tree.n
    ws_a, ws_b = K.workspace(n), K.workspace(n)
    WR_a, Wp_a = np.zeros((n, 3, 3)), np.zeros((n, 3))
    WR_b, Wp_b = np.zeros((n, 3, 3)), np.zeros((n, 3))
    fields = np.zeros((3, NS))
    done = events = 0
    for k in range(cap - 1):
        if a_pl.fallen is not None:
            break
        cmd = rng.normal(size=NJ) * 15.0
        info = TreeInfo.of(a_pl.tree, 'head_top')
        # the Python chain (PlantNode._step_once before plant_period)
        tau = np.zeros(n)
        tau[info.perm] = info.sgn * cmd
        K._joint_transforms(a_pl.kt, a_pl.q, ws_a.R, ws_a.ph)
        C.world_frames(a_pl.kt, ws_a, WR_a, Wp_a)
        log_step(a_pl.kt, a_pl.geo, a_pl.q, a_pl.qd, tau, a_pl.kernel_buffers().hs.mode, a_pl.W_p_root,
                 np.int64(info.head_body), info.head_off, a_pl.root.side == 'right', np.int64(a_pl.t_ns),
                 WR_a, Wp_a, logs[0], counts[0])
        a_pl.step(tau=tau)
        # the one call
        tree = b_pl.tree
        args = _period_args(b_pl, TreeInfo.of(tree, 'head_top'), ws_b, WR_b, Wp_b, logs[1], counts[1],
                            fields)
        code, used = plant_period(args, cmd, np.int64(b_pl.t_ns))
        assert np.array_equal(args.tau, tau)
        b_pl.finish_advance(code=code, used=used, tau=args.tau)
        assert a_pl.t_ns == b_pl.t_ns and a_pl.root == b_pl.root
        assert a_pl.q.tobytes() == b_pl.q.tobytes() and a_pl.qd.tobytes() == b_pl.qd.tobytes()
        assert a_pl.events == b_pl.events and a_pl.books == b_pl.books
        assert WR_a.tobytes() == WR_b.tobytes() and Wp_a.tobytes() == Wp_b.tobytes()
        if code == C.R_DONE and b_pl.tree is tree:
            nb_info = TreeInfo.of(tree, 'head_top')
            q, qd, W = b_pl.q, b_pl.qd, b_pl.W_p_root
            pos = np.concatenate([nb_info.sgn * q[nb_info.perm], [W[0], W[1], W[2], q[0], q[1]]])
            vel = np.concatenate([nb_info.sgn * qd[nb_info.perm], [0.0, 0.0, 0.0, qd[0], qd[1]]])
            eff = np.concatenate([cmd, np.zeros(5)])
            assert fields[0].tobytes() == pos.tobytes() and fields[1].tobytes() == vel.tobytes()
            assert fields[2].tobytes() == eff.tobytes()
            done += 1
        events = len(b_pl.events)
    assert counts[0][0] == counts[1][0] > 100
    assert logs[0].tobytes() == logs[1].tobytes()
    assert a_pl.fallen == b_pl.fallen
    # the scenario reached what it is for: quiet periods, events, and the fall's stop
    kinds = {e.kind for e in b_pl.events}
    assert done > 3000 and events > 500 and b_pl.fallen is not None
    assert b_pl.steps >= 1 and {'exchange', 'repivot', 'touchdown', 'support_slip'} <= kinds


def test_controller_period_is_the_core_s_command_bit_for_bit(model, rng):
    """Random states of both supports: controller_period's command equals
    state_coordinates -> ControllerCore.torque -> sign/permutation, bit for bit."""
    from biped_control.compiled import tree_points
    from biped_sim.tree import Root

    params = control_params(model.config, case=4)
    for side, pivot in (('left', 'toe'), ('right', 'heel')):
        tree = model.tree(Root(side, pivot))
        n = tree.n
        hb, hoff, roff = tree_points(tree, params)
        perm = np.array([tree.joint_names.index(j) for j in T.JOINT_NAMES], dtype=np.int64)
        sgn = np.asarray(tree.sign, dtype=float)[perm]
        kt = K.pack(tree)
        ref, ours = ControllerCore(params, n=n), ControllerCore(params, n=n)
        q0 = np.zeros(n)
        for core in (ref, ours):
            core.start(kt, q0, np.array([0.0, 0.1, 0.0]), ref_off=roff)
        a = ControllerArgs(kt=kt, perm=perm, sgn=sgn, head_body=np.int64(hb), head_off=hoff, ref_off=roff,
                           support_right=side == 'right', ctl=ours.ctl, p=ours.p, iv=ours.iv, ws=ours.ws,
                           WR=ours.WR, Wp=ours.Wp, row=ours.row, tau=ours.tau, q=np.zeros(n), W=np.zeros(3),
                           cmd=np.zeros(NJ))
        for k in range(20):
            position = rng.normal(size=NS) * 0.3
            t_ns = 200_000 * (k + 1) * 37
            free = bool(k % 2)
            q = np.zeros(n)
            W = state_coordinates(position, perm, sgn, q)
            tau = ref.torque(kt, q, W, t_ns=t_ns, support_right=side == 'right', free_floating=free,
                             head_body=np.int64(hb), head_off=hoff, ref_off=roff)
            want = sgn * tau[perm]
            controller_period(a, position, t_ns * 1e-9, free)
            assert a.cmd.tobytes() == want.tobytes()
            assert a.q.tobytes() == q.tobytes() and a.W.tobytes() == W.tobytes()
            assert np.any(want != 0.0)


@pytest.mark.parametrize('field', ['perm', 'fields'])
def test_period_args_are_one_record(model, field):
    """The record holds the arrays themselves (the kernel writes the node's buffers)."""
    pl = Plant(model)
    n = pl.tree.n
    info = TreeInfo.of(pl.tree, 'head_top')
    fields = np.zeros((3, NS))
    a = _period_args(pl, info, K.workspace(n), np.zeros((n, 3, 3)), np.zeros((n, 3)),
                     np.zeros((4, L_LEN)), np.zeros(1, dtype=np.int64), fields)
    assert getattr(a, field) is (info.perm if field == 'perm' else fields)


def test_quiet_period_is_plant_period_and_leaves_the_state_s_cdr(model):
    """The rclpy plant's fast-path kernel (quiet_period) on the seeded scenario of the test
    above: the same periods as plant_period bit for bit; quiet exactly where the period was
    one whole advance with no event and the same contact mode, and then the CDR it leaves is
    wire.joint_state_cdr of the state's fields, byte for byte; a command that is not finite
    is refused before anything is done."""
    from vla_biped.nodes.plant_period import Q_BAD, quiet_period
    from vla_biped.nodes.wire import joint_state_cdr

    rng, a_pl, b_pl, cap, logs, counts = _twin_plants(model)
    n = a_pl.tree.n
    fa, fb = np.zeros((3, NS)), np.zeros((3, NS))
    bufs = [(K.workspace(n), np.zeros((n, 3, 3)), np.zeros((n, 3))) for _ in range(2)]
    quiet_n = loud_n = refused = 0
    for k in range(cap - 1):
        if a_pl.fallen is not None:
            break
        cmd = rng.normal(size=NJ) * 15.0
        aa = _period_args(a_pl, TreeInfo.of(a_pl.tree, 'head_top'), *bufs[0], logs[0], counts[0], fa)
        code_a, used_a = plant_period(aa, cmd, np.int64(a_pl.t_ns))
        tree = b_pl.tree
        ab = _period_args(b_pl, TreeInfo.of(tree, 'head_top'), *bufs[1], logs[1], counts[1], fb)
        if k % 97 == 5:
            # a command with a NaN: refused, nothing touched
            bad = cmd.copy()
            bad[k % NJ] = np.nan
            before = (b_pl.q.tobytes(), b_pl.qd.tobytes(), int(counts[1][0]), ab.cdr.tobytes())
            assert quiet_period(ab, bad, np.int64(b_pl.t_ns)) == (Q_BAD, 0.0, False)
            assert (b_pl.q.tobytes(), b_pl.qd.tobytes(), int(counts[1][0]), ab.cdr.tobytes()) == before
            refused += 1
        mode0 = b_pl.kernel_buffers().hs.mode.copy()
        # the command as the node's decoder gives it: a read-only view of CDR bytes
        view = np.frombuffer(cmd.tobytes(), dtype=np.float64)
        code_b, used_b, quiet = quiet_period(ab, view, np.int64(b_pl.t_ns))
        assert (code_a, used_a) == (code_b, used_b)
        evn = int(b_pl.kernel_buffers().sc.evn[0])
        same_mode = np.array_equal(b_pl.kernel_buffers().hs.mode, mode0)
        assert quiet == (code_b == C.R_DONE and evn == 0 and same_mode)
        for pl, args, code, used in ((a_pl, aa, code_a, used_a), (b_pl, ab, code_b, used_b)):
            pl.finish_advance(code=code, used=used, tau=args.tau)
        assert a_pl.q.tobytes() == b_pl.q.tobytes() and a_pl.qd.tobytes() == b_pl.qd.tobytes()
        assert a_pl.events == b_pl.events and a_pl.books == b_pl.books
        if quiet:
            frame = T.frame_of(b_pl.root.side, b_pl.root.pivot)
            assert ab.cdr.tobytes() == joint_state_cdr(b_pl.t_ns, frame, T.STATE_JOINT_NAMES,
                                                       fb[0], fb[1], fb[2])
            quiet_n += 1
        else:
            loud_n += 1
    assert logs[0].tobytes() == logs[1].tobytes() and counts[0][0] == counts[1][0] > 100
    assert a_pl.fallen == b_pl.fallen and b_pl.fallen is not None
    assert quiet_n > 2000 and loud_n > 100 and refused > 10
