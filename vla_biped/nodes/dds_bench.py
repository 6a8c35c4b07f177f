"""Speed of the node graph over real DDS (rclpy, Fast DDS, loopback), and its baseline.

* :func:`pingpong_real_time_factor`: bare rclpy, two processes: one ``JointState`` (16
  joints) out, one ``Float64MultiArray`` (16 efforts) back per sampling period of 0.2 ms --
  the least a lockstep plant/controller pair over DDS can do per period; simulated seconds
  (rounds x 0.2 ms) per wall second; with the executor the nodes use
  (:func:`vla_biped.ros.runtime.make_executor`), so the ratio compares like with like;
* :func:`graph_real_time_factor`: the four node processes (``biped launch``), the plant's
  own figure for the run (simulated time over the wall time from t = 0 to the end, start-up
  and handshake not included).

``biped bench --only dds`` measures both in one command, alternating, three times each
(:func:`dds_bench`), so their ratio is a like-for-like comparison on the same (loaded)
machine.  Python here: ``python -m vla_biped.nodes.dds_bench
pong N`` is the pong process.
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

from vla_biped.ros.runtime import make_executor

PERIOD_S = 2e-4
_NJ = 16


def _depth(listened: bool) -> int:
    """The writers' history: with a listener, the nodes' (``topics.WRITER_DEPTH``), so that a
    listener behind by a few rounds on loaded cores loses nothing, as the recorder does not;
    the lockstep reader alone is never more than one behind."""
    from .topics import WRITER_DEPTH

    return WRITER_DEPTH if listened else 10


def _pong(rounds: int, events: bool = True, listened: bool = False) -> int:
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('bench_pong')
    out = node.create_publisher(Float64MultiArray, '/bench/command', _depth(listened))
    n = [0]

    def on_state(msg):
        cmd = Float64MultiArray()
        cmd.data = msg.position
        out.publish(cmd)
        n[0] += 1

    node.create_subscription(JointState, '/bench/state', on_state, 10)
    return _spin_until(node, n, rounds, events=events, publishers=(out,))


def _spin_until(node, n: list, want: int, *, events: bool = True, publishers=()) -> int:
    """Spin ``node`` until its counter ``n[0]`` reaches ``want``, then end the process's
    rclpy (a bench helper process's main).  ``publishers``' messages are delivered to their
    matched readers first, as the nodes' drain does: the last answer published just before
    the writer goes was otherwise lost now and then, and the ping waited for it."""
    import rclpy
    from rclpy.duration import Duration

    ex = make_executor(events=events)
    ex.add_node(node)
    try:
        while rclpy.ok() and n[0] < want:
            ex.spin_once(timeout_sec=1.0)
        for pub in publishers:
            pub.wait_for_all_acked(Duration(seconds=5.0))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _listen(messages: int) -> int:
    """The listener process: a third reader of both ping-pong topics that only takes
    (what a recorder adds to the lockstep's publishes at the least), until ``messages``."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('bench_listen')
    n = [0]

    def count(msg):
        n[0] += 1

    # deep enough that nothing is dropped while this process waits for a core
    node.create_subscription(JointState, '/bench/state', count, 1000)
    node.create_subscription(Float64MultiArray, '/bench/command', count, 1000)
    return _spin_until(node, n, messages)


def pingpong_real_time_factor(rounds: int = 2000, env: Optional[dict] = None, *,
                              events: bool = True, listener: bool = False) -> float:
    """Simulated seconds per wall second of the bare JointState/Float64MultiArray lockstep
    (``events``: with the nodes' executor, else rclpy's SingleThreadedExecutor;
    ``listener``: with a third process reading both topics, as a recorder does)."""
    import array

    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from .launcher import ros_env

    env = ros_env(env)
    warm = 50
    pong = subprocess.Popen([sys.executable, '-m', 'vla_biped.nodes.dds_bench', 'pong',
                             str(rounds + warm), str(int(events)), str(int(listener))], env=env,
                            stdin=subprocess.DEVNULL)
    listen = None
    if listener:
        listen = subprocess.Popen([sys.executable, '-m', 'vla_biped.nodes.dds_bench', 'listen',
                                   str(2 * (rounds + warm))], env=env, stdin=subprocess.DEVNULL)
    readers = 2 if listener else 1
    os.environ.update({k: v for k, v in env.items() if k.startswith('ROS_')})
    rclpy.init()
    node = rclpy.create_node('bench_ping')
    try:
        pub = node.create_publisher(JointState, '/bench/state', _depth(listener))
        got = [0]
        node.create_subscription(Float64MultiArray, '/bench/command',
                                 lambda m: got.__setitem__(0, got[0] + 1), 10)
        ex = make_executor(events=events)
        ex.add_node(node)
        t0 = time.monotonic()
        while (pub.get_subscription_count() < readers or node.count_publishers('/bench/command') < 1
               or node.count_subscribers('/bench/command') < readers):
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() - t0 > 60:
                raise RuntimeError('bench pong did not connect within 60 s')
        time.sleep(0.2)   # let the reverse direction match too
        names = [f'j{i}' for i in range(_NJ)]
        zeros = array.array('d', [0.0] * _NJ)

        def one(k):
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 200_000, 1_000_000_000)
            m.name = names
            m.position = zeros
            m.velocity = zeros
            want = got[0] + 1
            pub.publish(m)
            t_sent = time.monotonic()
            while got[0] < want:
                ex.spin_once(timeout_sec=1.0)
                if time.monotonic() - t_sent > 60:
                    raise RuntimeError(f'bench pong did not answer round {k} within 60 s '
                                       f'(pong exit status {pong.poll()})')

        for k in range(warm):
            one(k)
        t = time.perf_counter()
        for k in range(rounds):
            one(warm + k)
        wall = time.perf_counter() - t
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in (pong, listen):
            if p is None:
                continue
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    if listen is not None and listen.returncode != 0:
        # a listener that missed messages did not read what a recorder must
        raise RuntimeError(f'bench listener did not take all {2 * (rounds + warm)} messages '
                           f'(exit {listen.returncode})')
    return rounds * PERIOD_S / wall


_RTF = re.compile(r'real-time factor ([0-9.]+)')


def graph_real_time_factor(duration_s: float = 0.5, *, record: bool = True,
                           env: Optional[dict] = None) -> float:
    """The plant's real-time factor of a ``biped launch`` run of ``duration_s``."""
    from .graph import default_params_file
    from .launcher import NODES, Launch

    lines = []
    with tempfile.TemporaryDirectory(prefix='vla_biped_dds_') as tmp:
        nodes = [n for n in NODES if record or n != 'recorder']
        ros_args = [] if record else ['-p', 'wait_for:=[controller, vision]']
        launch = Launch(default_params_file(), ros_args=ros_args, env=env, cwd=tmp,
                        node_args={'plant': ['-p', f'plant:duration_s:={float(duration_s)!r}'],
                                   'recorder': ['-p', f'recorder:bag_path:={Path(tmp) / "bag"}']},
                        on_line=lambda node, line: lines.append((node, line)),
                        out=open(os.devnull, 'w'), nodes=nodes)
        status = launch.run()
    found = [float(m.group(1)) for node, line in lines if node == 'plant'
             for m in [_RTF.search(line)] if m]
    if status != 0 or not found:
        tail = '\n'.join(f'[{n}] {l}' for n, l in lines[-20:])
        raise RuntimeError(f'the graph run failed (exit {status}):\n{tail}')
    return found[-1]


def dds_bench(quick: bool = False, pairs: Optional[int] = None) -> dict:
    """``biped bench`` figures: graph and ping-pong real-time factors, same command.

    The graph and the ping-pong run ``pairs`` times (default 3, ``quick`` 1), alternating,
    and the figures are the medians: on these shared cores one run of either can fall by a
    third for a second or two (seen: a graph at 0.42 between ping-pongs at 0.75), and a
    ratio of two single runs then says more of the machine than of the graph.  The ratio
    ``dds_graph_over_pingpong`` is the median of the pairs' ratios (each pair's two runs
    next to each other in time); the pairs' own figures are reported too."""
    rounds = 1000 if quick else 5000
    dur = 0.2 if quick else 1.0
    pairs = (1 if quick else 3) if pairs is None else int(pairs)
    pings, graphs = [], []
    for _ in range(pairs):
        pings.append(pingpong_real_time_factor(rounds))
        graphs.append(graph_real_time_factor(dur))
    ratios = [g / p for g, p in zip(graphs, pings) if p > 0]
    ping, graph = statistics.median(pings), statistics.median(graphs)
    ping_st = pingpong_real_time_factor(rounds, events=False)
    # a third process reading both topics: the least recording adds to the lockstep
    ping_rec = pingpong_real_time_factor(rounds, listener=True)
    # the same graph without the recorder: what recording every topic costs the lockstep
    bare = graph_real_time_factor(dur, record=False)
    return {'dds_pingpong_real_time_factor': round(ping, 4),
            'dds_pingpong_single_threaded_real_time_factor': round(ping_st, 4),
            'dds_pingpong_listened_real_time_factor': round(ping_rec, 4),
            'dds_graph_real_time_factor': round(graph, 4),
            'dds_graph_over_pingpong': round(statistics.median(ratios), 3) if ratios else None,
            'dds_graph_over_pingpong_pairs': [round(r, 3) for r in ratios],
            'dds_pingpong_pairs_real_time_factor': [round(x, 4) for x in pings],
            'dds_graph_pairs_real_time_factor': [round(x, 4) for x in graphs],
            'dds_graph_no_recorder_real_time_factor': round(bare, 4),
            'dds_graph_no_recorder_over_pingpong': round(bare / ping, 3) if ping > 0 else None,
            'dds_graph_over_listened_pingpong': round(graph / ping_rec, 3) if ping_rec > 0 else None,
            'dds_graph_duration_s': dur, 'dds_pingpong_rounds': rounds, 'dds_pairs': pairs}


if __name__ == '__main__':   # pragma: no cover - the pong process
    if len(sys.argv) == 5 and sys.argv[1] == 'pong':
        raise SystemExit(_pong(int(sys.argv[2]), bool(int(sys.argv[3])), bool(int(sys.argv[4]))))
    if len(sys.argv) == 3 and sys.argv[1] == 'listen':
        raise SystemExit(_listen(int(sys.argv[2])))
    raise SystemExit('usage: python -m vla_biped.nodes.dds_bench pong ROUNDS EVENTS(0|1) LISTENED(0|1) | '
                     'listen MESSAGES')
