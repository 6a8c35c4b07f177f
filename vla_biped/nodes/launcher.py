"""``biped launch``: the node graph as separate processes, without ros2launch.

Each node runs in its own process, the way ``ros2 launch vla_biped walk.launch.py`` starts
it (``python -m vla_biped.nodes.<node>_node --ros-args --params-file config/params.yaml
...``): ``recorder``, ``vision`` and ``controller`` first, ``plant`` last; the start
handshake (:mod:`vla_biped.nodes.handshake`) makes the plant wait until every subscriber is
matched.  The output of every process is printed line by line with a ``[node]`` prefix.

The run ends when the plant exits (duration, fall, controller lost); then the other nodes are
sent SIGINT, the recorder last (it takes what is still in flight, then finishes the bag).
Ctrl-C (or SIGTERM) ends the run early the same way, the plant first (it reports the run as
interrupted).  The exit status is the plant's (0 duration or fall, 3 controller lost, 130
interrupted; see ``plant_node.EXIT_STATUS``).

Every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the environment sets
it: the DDS traffic of a run stays on this machine.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from vla_biped.ros import RosRuntimeError

#: start order: the plant last, so that it does not wait long in its handshake
NODES = ('recorder', 'vision', 'controller', 'plant')


def node_command(node: str, params_file: Optional[Path], ros_args: Sequence[str] = ()) -> List[str]:
    """The command line of one node process (as ``ros2 run vla_biped <node>`` would be)."""
    if node not in NODES:
        raise RosRuntimeError(f'unknown node {node!r}; the graph has {list(NODES)}')
    cmd = [sys.executable, '-m', f'vla_biped.nodes.{node}_node', '--ros-args']
    if params_file:
        cmd += ['--params-file', str(params_file)]
    return cmd + list(ros_args)


def ros_env(base: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """The environment of a node process: DDS on this machine unless told otherwise."""
    env = dict(os.environ if base is None else base)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


class Launch:
    """The processes of one run.  ``on_line(node, line)`` sees every output line (default:
    printed with its prefix to ``out``)."""

    def __init__(self, params_file: Optional[Path], *, ros_args: Sequence[str] = (),
                 node_args: Optional[Dict[str, Sequence[str]]] = None,
                 env: Optional[Dict[str, str]] = None, cwd=None,
                 on_line: Optional[Callable[[str, str], None]] = None, out=None,
                 nodes: Sequence[str] = NODES):
        self.params_file = params_file
        self.ros_args = list(ros_args)
        self.node_args = dict(node_args or {})
        self.env = ros_env(env)
        self.cwd = cwd
        self.out = out if out is not None else sys.stdout
        self.on_line = on_line
        self.nodes = list(nodes)
        self.procs: Dict[str, subprocess.Popen] = {}
        self._threads: List[threading.Thread] = []
        self._lock = threading.Lock()

    def _pump(self, node: str, stream):
        width = max(len(n) for n in self.nodes)
        for raw in iter(stream.readline, b''):
            line = raw.decode(errors='replace').rstrip('\n')
            if self.on_line is not None:
                self.on_line(node, line)
            with self._lock:
                print(f'[{node:<{width}}] {line}', file=self.out, flush=True)
        stream.close()

    def start(self, nodes: Optional[Sequence[str]] = None):
        """Start ``nodes`` (default: every node of this launch not started yet)."""
        for node in (self.nodes if nodes is None else nodes):
            if node in self.procs:
                continue
            cmd = node_command(node, self.params_file,
                               self.ros_args + list(self.node_args.get(node, ())))
            # own session: a terminal's Ctrl-C reaches the launcher only, which stops the
            # nodes in order (plant first, recorder last)
            p = subprocess.Popen(cmd, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 start_new_session=True)
            self.procs[node] = p
            t = threading.Thread(target=self._pump, args=(node, p.stdout), daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def _stop(self, node: str, timeout_s: float) -> Optional[int]:
        p = self.procs.get(node)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop(self, timeout_s: float = 20.0) -> Dict[str, Optional[int]]:
        """SIGINT to every node still running, plant first and recorder last; a node that
        does not exit within ``timeout_s`` is killed.  Returns the exit statuses."""
        codes = {}
        for node in ('plant', 'vision', 'controller', 'recorder'):
            if node in self.procs:
                codes[node] = self._stop(node, timeout_s)
        for t in self._threads:
            t.join(timeout=5.0)
        return codes

    def wait(self, timeout_s: Optional[float] = None) -> Dict[str, Optional[int]]:
        """Until the plant exits (or any other node fails first), then stop the rest."""
        t0 = time.monotonic()
        plant = self.procs.get('plant')
        while True:
            if plant is not None and plant.poll() is not None:
                break
            failed = [n for n, p in list(self.procs.items()) if p.poll() not in (None, 0)]
            if failed:
                break
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                break
            time.sleep(0.05)
        return self.stop()

    def run(self, first: Optional[Sequence[str]] = None) -> int:
        """Start (``first``: only these; the caller starts the others later with
        :meth:`start`), wait for the plant (Ctrl-C / SIGTERM stop it early), stop the rest;
        the plant's exit status (1 where another node failed first)."""
        def term(signum, frame):
            raise KeyboardInterrupt

        old = signal.signal(signal.SIGTERM, term) \
            if threading.current_thread() is threading.main_thread() else None
        try:
            self.start(first)
            try:
                codes = self.wait()
            except KeyboardInterrupt:
                codes = self.stop()
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)
        plant = codes.get('plant')
        if plant is None or plant < 0:
            return 1
        others = [c for n, c in codes.items() if n != 'plant' and c not in (0, None)]
        return plant if plant != 0 or not others else 1


__all__ = ['NODES', 'Launch', 'node_command', 'ros_env']
