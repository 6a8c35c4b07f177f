"""The ``recorder`` node: every topic of the table into a rosbag2 MCAP bag
(``ros2 run vla_biped recorder``).

Writes with :class:`biped_sim.ros.recorder.BagRecorder` (profile ros2, ros2msg schemas, cdr
messages, offered QoS metadata, metadata.yaml at close; chunks with CRCs so that a SIGKILL
loses at most the chunk in progress).  Every message's log time is the **simulated** time:

* embedded runtime: the recorder taps the context (``EmbeddedContext.add_tap``) and writes
  each message at its publication, with the sim time then (no subscription queue can drop
  one), serialized by the fast CDR of :mod:`biped_sim.nodes.wire` and appended straight to
  the MCAP chunk in progress (:meth:`BagRecorder.make_tap`);
* rclpy: one subscription per topic with the table's QoS, each message written at the
  node's clock (``/clock``, use_sim_time).  (The launch file records with ``ros2 bag record
  -s mcap --use-sim-time`` instead; this node is the alternative that needs no rosbag2.)

Parameters: ``bag_path`` (the bag directory; '' = ``vla_biped_<date>_<time>`` in the current
directory; it must not exist), ``compression`` (zstd | lz4 | none, per chunk),
``chunk_size`` [bytes], ``flush_interval_s`` (simulated seconds after which a chunk is
ended even if not full: the most a SIGKILL loses; 0 = only by size), ``topics`` (default:
every topic of the table).  The bag is finished by :meth:`close` (also on destroy, so on
Ctrl-C / SIGTERM under ``run_node``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

from biped_sim.ros import ParamError, RecorderError
from biped_sim.ros.recorder import BagRecorder
from biped_sim.ros.runtime import EMBEDDED, NodeBase, run_node

from . import topics as T
from .wire import SERIALIZERS


class RecorderNode(NodeBase):
    """The recorder node (see the module doc).  ``custom_data``: extra bag metadata."""

    def __init__(self, *, node_name: str = 'recorder', custom_data: Optional[dict] = None,
                 **kwargs):
        super().__init__(node_name, **kwargs)
        par = self.declare_parameter
        fqn = self.get_fully_qualified_name()
        bag_path = par('bag_path', '').value
        compression = par('compression', 'zstd').value
        chunk_size = par('chunk_size', 1 << 20).value
        flush_s = par('flush_interval_s', 1.0).value
        names = par('topics', [t.name for t in T.TOPICS]).value
        unknown = [n for n in names if n not in T.TOPIC_BY_NAME]
        if unknown:
            raise ParamError(f"{fqn}: parameter 'topics' names unknown topic(s) {unknown}; the "
                             f'table has {[t.name for t in T.TOPICS]}', name='topics')
        if not bag_path:
            bag_path = time.strftime('vla_biped_%Y_%m_%d-%H_%M_%S')
        self.topics = {n: (T.topic(n).type, T.topic(n).qos) for n in names}
        try:
            self.bag = BagRecorder(
                Path(bag_path), self.topics, chunk_size=chunk_size, compression=compression,
                flush_interval_ns=int(flush_s * 1e9) if flush_s > 0 else None,
                custom_data=dict(custom_data or {}, **{'vla_biped.recorder': fqn}))
        except RecorderError as exc:
            raise RecorderError(f'{fqn}: {exc}') from exc
        self.path = self.bag.path
        self._tap = None
        if self.runtime == EMBEDDED:
            # the bag's own tap: one call per message, straight into the chunk in progress
            self._tap_fn = self.bag.make_tap(SERIALIZERS)
            self._tap = self.context.add_tap(self._tap_fn, topics=list(self.topics))
        else:
            for n, (type_name, qos) in self.topics.items():
                self.create_subscription(type_name, n, self._writer(n), qos)

    def _on_tap(self, topic, type_name, msg, t_ns):
        """What the tap does with one message (the tap is :meth:`BagRecorder.make_tap`'s)."""
        self._tap_fn(topic, type_name, msg, t_ns)

    def _writer(self, topic):
        clock = self.get_clock()

        def cb(msg):
            self.bag.write(topic, msg, int(clock.now()))
        return cb

    @property
    def message_counts(self):
        return self.bag.message_counts

    def close(self):
        """Finish the bag (idempotent)."""
        if self._tap is not None:
            self.context.remove_tap(self._tap)
            self._tap = None
        self.bag.close()

    def destroy_node(self):
        self.close()
        super().destroy_node()


def main(args=None):
    """``ros2 run vla_biped recorder --ros-args -p bag_path:=my_bag``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
