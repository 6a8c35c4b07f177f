"""Test support: synthetic bags (kinematic, every topic at the stack's rates, a known return
map) for the analysis tests and the ``analysis`` benchmark figure.

Not part of the package: ``biped bench`` loads this file from the source tree (see
``vla_biped.analysis.cli``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from vla_biped.analysis.pelvis import TreeMaps
from vla_biped.nodes import topics as T

def synthesize_bag(path, *, duration_s: float = 1.0, step_time_s: float = 0.1, multipliers=None,
                   e0=None, writer: str = 'stack', model=None, chunk_size: int = 1 << 20,
                   compression: str = 'zstd', custom_data: Optional[dict] = None,
                   layout: str = 'state') -> dict:
    """Write a kinematic bag with every topic of the table at the stack's rates, whose
    Poincare section follows a *known* linear return map (for tests and benchmarks; no
    dynamics: the joint trajectories are smooth functions of the step phase).

    Every ``step_time_s`` the support side changes.  The section state at exchange i (tree
    coordinates of the old support tree, as /gait/exchange_state records them) is
    ``x* + V e_i`` with ``e_{i+1} = M e_i``, M real with eigenvalues ``multipliers``
    (default 0.6 and 0.4 +- 0.3 i) and V a fixed 6 x 3 map into (q8, q8_dot, q4, q5, q4_dot,
    q5_dot).  ``writer``: 'stack' (BagRecorder) or 'rosbags' (``rosbags.rosbag2.Writer``
    with its own MCAP storage, as a third-party recorder).  ``layout``: 'state' (the
    stack's: the full state in /joint_states, /clock every 5 periods and at events,
    /head_pose/ground_truth every 50, the true head point) or 'legacy' (the previous layout:
    /support/joint_states, /clock and a made-up ground truth every period).  Returns what
    was written (multipliers, steps, periods, messages).
    """
    if layout not in ('state', 'legacy'):
        raise ValueError(f'layout must be state or legacy, got {layout!r}')
    legacy = layout == 'legacy'
    table = {t.name: (t.type, t.qos) for t in T.TOPICS}
    if legacy:
        table['/support/joint_states'] = ('sensor_msgs/msg/JointState', table['/joint_states'][1])
    from vla_biped.nodes.wire import SERIALIZERS, Wire

    if model is None:
        from biped_sim.model import load
        model = load()
    maps = TreeMaps(model)
    dt_ns = int(model.config.sampling_time_ns)
    n_per = int(round(duration_s * 1e9 / dt_ns))
    step_p = int(round(step_time_s * 1e9 / dt_ns))
    lam = np.asarray(multipliers if multipliers is not None else [0.6, 0.4 + 0.3j, 0.4 - 0.3j])
    # a real matrix with these eigenvalues: real blocks for real ones, rotation-scaling for pairs
    blocks, used = [], set()
    for i, l in enumerate(lam):
        if i in used:
            continue
        if abs(l.imag) < 1e-15:
            blocks.append(np.array([[l.real]]))
            used.add(i)
        else:
            j = next(k for k in range(len(lam)) if k not in used and k != i and abs(lam[k] - np.conj(l)) < 1e-12)
            used |= {i, j}
            blocks.append(np.array([[l.real, -abs(l.imag)], [abs(l.imag), l.real]]))
    d = sum(b.shape[0] for b in blocks)
    M = np.zeros((d, d))
    k = 0
    for b in blocks:
        M[k:k + b.shape[0], k:k + b.shape[0]] = b
        k += b.shape[0]
    rng = np.random.default_rng(7)
    S = rng.normal(size=(d, d)) + 2 * np.eye(d)
    M = S @ M @ np.linalg.inv(S)
    V = rng.normal(size=(6, d)) * np.array([[0.05], [0.5], [0.05], [0.05], [0.5], [0.5]])
    e = np.asarray(e0, float) if e0 is not None else np.ones(d)
    sect_idx = (8, 4, 5)
    x_star_q = np.zeros(18)
    x_star_q[2:8] = (0.1, 0.3, -0.2, 0.25, -0.3, 0.05)
    x_star_q[8] = 0.12
    x_star_qd = np.zeros(18)
    x_star_qd[8], x_star_qd[4], x_star_qd[5] = -0.4, 0.8, -1.1

    w = Wire()
    ser = {t: SERIALIZERS.get(typ) for t, (typ, _) in table.items()}
    psi = str(model.config.choice('psi_point'))
    msgs = 0
    if writer == 'stack':
        from vla_biped.ros.recorder import BagRecorder
        rec = BagRecorder(path, table, chunk_size=chunk_size, compression=compression,
                          custom_data=custom_data)

        def put(topic, msg, t):
            f = ser[topic]
            rec.write(topic, f(msg) if f is not None else msg, t)

        def close():
            rec.close()
    elif writer == 'rosbags':
        from rosbags.rosbag2 import StoragePlugin, Writer
        from vla_biped.ros.messages import typestore
        from vla_biped.ros.qos import to_rosbags

        ts = typestore()
        wr = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        for kk, vv in (custom_data or {}).items():
            wr.set_custom_data(str(kk), str(vv))
        wr.open()
        conns = {name: wr.add_connection(name, typ, typestore=ts, offered_qos_profiles=[to_rosbags(qos)])
                 for name, (typ, qos) in table.items()}

        def put(topic, msg, t):
            f = ser[topic]
            wr.write(conns[topic], t, f(msg) if f is not None else ts.serialize_cdr(msg, table[topic][0]))

        def close():
            wr.close()
    else:
        raise ValueError(f'writer must be stack or rosbags, got {writer!r}')

    def anat(r, q):
        return maps.sgn[r] * q[maps.perm[r]]

    try:
        from biped_sim.urdf import urdf_string
        put('/robot_description', w.string(urdf_string(model)), 0)
        side = 0               # 0 left, 1 right
        W = np.array([-0.135, 0.0, 0.0])
        foot_y = 0.0
        put('/gait/support_side', w.string('left'), 0)
        put('/gait/mode', w.string('flat-stick/air'), 0)
        put('/gait/footstep', w.point_stamped(0, 'world', (W[0], foot_y, 0.07)), 0)
        books = np.zeros(len(T.ENERGY_FIELDS))   # the rooted support never pulls here: pull fields 0
        books[11] = books[10] = 600.0
        steps = 0
        for k in range(n_per + 1):
            t = k * dt_ns
            kk = k % step_p
            final = k == n_per
            if legacy or k % 50 == 0 or final or (k and kk == 0) or kk == step_p // 2:
                put('/clock', w.clock(t), t)
            if k and kk == 0:
                # support exchange at t: the state before re-rooting, then a new footstep
                steps += 1
                e = M @ e
                r_old = 2 * side
                x = V @ e
                q = x_star_q.copy()
                qd = x_star_qd.copy()
                q[list(sect_idx)] += x[[0, 2, 3]]
                qd[list(sect_idx)] += x[[1, 4, 5]]
                pos = np.concatenate((anat(r_old, q), (W[0], W[1], W[2], q[0], q[1])))
                vel = np.concatenate((anat(r_old, qd), (0.0, 0.0, 0.0, qd[0], qd[1])))
                put('/gait/exchange_state', w.joint_state(t, f"{('left', 'right')[side]}_toe",
                                                          T.JOINT_NAMES + T.SUPPORT_JOINT_NAMES, pos, vel,
                                                          np.zeros(21)), t)
                side = 1 - side
                foot_y += 0.3
                W = np.array([0.135 if side else -0.135, foot_y, 0.0])
                sname = ('left', 'right')[side]
                put('/gait/events', w.diagnostic(0, 'exchange', 'stick; pivot toe', 'plant',
                                                 {'t_ns': str(t), 'side': sname}), t)
                put('/gait/footstep', w.point_stamped(t, 'world', (W[0], foot_y, 0.07)), t)
                put('/gait/support_side', w.string(sname), t)
                put('/gait/mode', w.string('flat-stick/air'), t)
            if kk == step_p // 2:
                put('/gait/events', w.diagnostic(0, 'touchdown', 'heel', 'plant',
                                                 {'t_ns': str(t), 'side': ('right', 'left')[side]}), t)
                put('/gait/mode', w.string('toe-stick/heel-stick'), t)
            ph = kk / step_p
            r = 2 * side
            q = x_star_q.copy()
            q[2:9] += 0.2 * np.sin(2 * np.pi * ph + np.arange(7))
            qd = x_star_qd.copy()
            qd[2:9] += 0.2 * 2 * np.pi / step_time_s * np.cos(2 * np.pi * ph + np.arange(7))
            tau = 5.0 * np.sin(2 * np.pi * ph + np.arange(16))
            books[0] += float(np.dot(tau, anat(r, qd))) * dt_ns * 1e-9
            if final:
                put('/gait/events', w.diagnostic(0, 'run_end', 'duration', 'plant',
                                                 {'t_ns': str(t), 'side': ('left', 'right')[side],
                                                  'steps': str(steps), 'sim_time_s': repr(t * 1e-9)}), t)
            if k % 50 == 0 or final:
                put('/energy', w.float64_array(books.copy(), [(nm, 1, 1) for nm in T.ENERGY_FIELDS]), t)
                zy = maps.pelvis_zy(r, maps.tree_q(r, anat(r, q)[None, :], q[None, 0:2]), W[None, :])[0]
                put('/tf', w.tf([(t, 'world', 'pelvis', (W[0], zy[1], zy[0]), (0.0, 0.0, 0.0, 1.0))]), t)
            if k and (k % 10 == 0 or final):
                put('/contact/left_foot', w.wrench_stamped(t - dt_ns, 'world', (0.0, 1.0, 300.0)), t)
                put('/contact/right_foot', w.wrench_stamped(t - dt_ns, 'world', (0.0, 0.0, 0.0)), t)
            frame = f"{('left', 'right')[side]}_toe"
            if legacy:
                put('/head_pose/ground_truth', w.pose_stamped(t, 'world', (W[0], W[1] + 0.1, 1.6),
                                                              (0.0, 0.0, 0.0, 1.0)), t)
                put('/head_pose', w.pose_cov_stamped(t, 'world', (W[0], W[1] + 0.1, 1.6), (0.0, 0.0, 0.0, 1.0)), t)
                put('/support/joint_states', w.joint_state(
                    t, frame, T.SUPPORT_JOINT_NAMES,
                    (W[0], W[1], W[2], q[0], q[1]), (0.0, 0.0, 0.0, qd[0], qd[1])), t)
                put('/joint_states', w.joint_state(t, '', T.JOINT_NAMES, anat(r, q), anat(r, qd),
                                                   np.zeros(16) if k == 0 else tau), t)
            else:
                if k % 50 == 0 or final:
                    hp = maps.head_point(r, maps.tree_q(r, anat(r, q)[None, :], q[None, 0:2]), W[None, :], psi)[0]
                    put('/head_pose/ground_truth', w.pose_stamped(t, 'world', hp, (0.0, 0.0, 0.0, 1.0)), t)
                    put('/head_pose', w.pose_cov_stamped(t, 'world', hp, (0.0, 0.0, 0.0, 1.0)), t)
                eff = np.zeros(21)
                if k:
                    eff[:16] = tau
                put('/joint_states', w.joint_state(
                    t, frame, T.STATE_JOINT_NAMES,
                    np.concatenate((anat(r, q), (W[0], W[1], W[2], q[0], q[1]))),
                    np.concatenate((anat(r, qd), (0.0, 0.0, 0.0, qd[0], qd[1]))), eff), t)
            if not final:
                put(T.COMMAND_TOPIC, w.float64_array(tau, [('joints', 16, 1)]), t)
            msgs += 8
    finally:
        close()
    # the section states written at the exchanges (q8, q8_dot, q4, q5, q4_dot, q5_dot), from
    # the construction itself: x* + V M^i e0, i = 1..steps
    x_star = np.array([x_star_q[8], x_star_qd[8], x_star_q[4], x_star_q[5], x_star_qd[4], x_star_qd[5]])
    e0_ = np.asarray(e0, float) if e0 is not None else np.ones(d)
    sections = np.array([x_star + V @ (np.linalg.matrix_power(M, i) @ e0_) for i in range(1, steps + 1)])
    return {'multipliers': lam, 'steps': steps, 'periods': n_per, 'M': M, 'V': V, 'sections': sections,
            'messages_approx': msgs}
