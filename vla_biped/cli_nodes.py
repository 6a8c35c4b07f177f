"""``biped launch``, ``biped topic`` and ``biped node``: start and inspect the node graph on
real ROS 2 (rclpy) without ros2cli, which has no PyPI wheel.

``biped topic list | info TOPIC | echo TOPIC | hz TOPIC`` and ``biped node list`` answer
from the live graph through rclpy's graph API, as ``ros2 topic`` / ``ros2 node`` would.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .commands import command


def _launch_args(p):
    p.add_argument("--params-file", help="ROS 2 params file (default: the package's config/params.yaml)")
    p.add_argument("--duration", type=float, help="simulated seconds (plant duration_s)")
    p.add_argument("--bag", help="bag directory (recorder bag_path; default vla_biped_<date>-<time>)")
    p.add_argument("-p", dest="params", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="parameter rule for every process, e.g. plant:tf_decimation:=10 (repeatable)")
    p.add_argument("-r", dest="remaps", action="append", default=[], metavar="FROM:=TO",
                   help="remapping rule for every process (repeatable)")
    p.add_argument("--no-recorder", action="store_true", help="run without the recorder (no bag)")


@command("launch", "start the node graph as separate rclpy processes (plant, vision, controller, "
                   "recorder); Ctrl-C stops them and finishes the bag", _launch_args)
def cmd_launch(args) -> int:
    from .nodes.graph import default_params_file
    from .nodes.launcher import NODES, Launch

    params_file = Path(args.params_file) if args.params_file else default_params_file()
    if params_file is not None and not params_file.is_file():
        print(f"biped: error: --params-file {params_file}: no such file", file=sys.stderr)
        return 2
    ros_args = []
    for rule in args.params:
        ros_args += ["-p", rule]
    for rule in args.remaps:
        ros_args += ["-r", rule]
    if getattr(args, "config", None):
        ros_args += ["-p", f"config:={Path(args.config).resolve()}"]
    node_args = {}
    nodes = [n for n in NODES if not (args.no_recorder and n == "recorder")]
    plant = []
    if args.duration is not None:
        # node-prefixed: rcl lets a node's own entry of the params file win over a bare rule
        plant += ["-p", f"plant:duration_s:={float(args.duration)!r}"]
    if args.no_recorder:
        wait = "[" + ", ".join(n for n in ("controller", "vision")) + "]"
        ros_args += ["-p", f"wait_for:={wait}"]
    node_args["plant"] = plant
    if args.bag:
        node_args["recorder"] = ["-p", f"recorder:bag_path:={Path(args.bag).resolve()}"]
    print(f"launching {', '.join(nodes)} ({params_file}); Ctrl-C stops the run", file=sys.stderr)
    return Launch(params_file, ros_args=ros_args, node_args=node_args, nodes=nodes).run()


# --------------------------------------------------------------------------- inspection

class _Graph:
    """A short-lived rclpy node that looks at the graph."""

    def __init__(self, name="biped_cli"):
        import rclpy

        from .nodes.launcher import ros_env

        import os
        os.environ.update({k: v for k, v in ros_env().items() if k.startswith("ROS_")})
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node(name, start_parameter_services=False)

    def settle(self, seconds):
        """Spin while discovery fills the graph."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def close(self):
        self.node.destroy_node()
        self.rclpy.try_shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _topic_args(p):
    sp = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    ls = sp.add_parser("list", help="topics of the live graph")
    ls.add_argument("-t", "--show-types", action="store_true")
    info = sp.add_parser("info", help="type, publishers and subscribers of a topic")
    info.add_argument("topic")
    info.add_argument("-v", "--verbose", action="store_true", help="every endpoint with its node and QoS")
    echo = sp.add_parser("echo", help="print the messages of a topic")
    echo.add_argument("topic")
    echo.add_argument("--once", action="store_true")
    echo.add_argument("-n", "--count", type=int, help="stop after this many messages")
    hz = sp.add_parser("hz", help="message rate of a topic (wall clock)")
    hz.add_argument("topic")
    hz.add_argument("-w", "--window", type=float, default=1.0, help="seconds per report (default 1)")
    hz.add_argument("-n", "--reports", type=int, help="stop after this many reports")
    for s in (ls, info, echo, hz):
        s.add_argument("--discovery", type=float, default=1.0,
                       help="seconds to wait for discovery first (default 1)")


def _type_of(g, topic):
    for name, types in g.node.get_topic_names_and_types():
        if name == topic:
            return types[0]
    return None


@command("topic", "inspect the topics of the live ROS 2 graph (list, info, echo, hz)", _topic_args)
def cmd_topic(args) -> int:
    with _Graph() as g:
        g.settle(args.discovery)
        if args.verb == "list":
            for name, types in sorted(g.node.get_topic_names_and_types()):
                print(f"{name} [{', '.join(types)}]" if args.show_types else name)
            return 0
        type_name = _type_of(g, args.topic)
        if type_name is None:
            print(f"biped: error: topic {args.topic!r} is not in the graph (is it running, "
                  f"in this ROS_DOMAIN_ID?)", file=sys.stderr)
            return 1
        if args.verb == "info":
            pubs = g.node.get_publishers_info_by_topic(args.topic)
            subs = g.node.get_subscriptions_info_by_topic(args.topic)
            print(f"Type: {type_name}\nPublisher count: {len(pubs)}\nSubscription count: {len(subs)}")
            if args.verbose:
                for kind, infos in (("Publisher", pubs), ("Subscription", subs)):
                    for i in infos:
                        q = i.qos_profile
                        print(f"  {kind}: node {i.node_namespace.rstrip('/')}/{i.node_name}, "
                              f"{q.history.name.lower()} {q.depth}, {q.reliability.name.lower()}, "
                              f"{q.durability.name.lower()}")
            return 0
        from .ros import messages as M

        if args.verb == "echo":
            try:
                cls = M.message_class(type_name, "rclpy")
            except M.MessageError as exc:
                print(f"biped: error: {exc}", file=sys.stderr)
                return 1
            n = 1 if args.once else args.count
            seen = []

            def cb(msg):
                seen.append(1)
                print(msg, flush=True)
                print("---", flush=True)

            g.node.create_subscription(cls, args.topic, cb, 100)
            while n is None or len(seen) < n:
                g.rclpy.spin_once(g.node, timeout_sec=0.1)
            return 0
        # hz: raw subscription, nothing decoded
        cls = M.message_class(type_name, "rclpy") if M.rclpy_available(type_name) else None
        if cls is None:
            print(f"biped: error: no message class for {type_name} here", file=sys.stderr)
            return 1
        stamps = []
        g.node.create_subscription(cls, args.topic, lambda data: stamps.append(time.monotonic()),
                                   1000, raw=True)
        reports = 0
        while not stamps:      # the first window opens with the first message
            g.rclpy.spin_once(g.node, timeout_sec=0.1)
        t_win = stamps[0]
        while args.reports is None or reports < args.reports:
            g.rclpy.spin_once(g.node, timeout_sec=0.01)
            now = time.monotonic()
            if now - t_win >= args.window:
                win = [s for s in stamps if s >= t_win]
                stamps.clear()
                rate = len(win) / (now - t_win)
                print(f"average rate: {rate:.3f}\n\tmessages: {len(win)} in {now - t_win:.3f} s",
                      flush=True)
                t_win = now
                reports += 1
        return 0


def _node_args(p):
    sp = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    ls = sp.add_parser("list", help="nodes of the live graph")
    ls.add_argument("--discovery", type=float, default=1.0)


@command("node", "inspect the nodes of the live ROS 2 graph (list)", _node_args)
def cmd_node(args) -> int:
    with _Graph() as g:
        g.settle(args.discovery)
        own = g.node.get_name()
        for name, ns in sorted(g.node.get_node_names_and_namespaces()):
            if name != own:
                print(f"{ns.rstrip('/')}/{name}")
    return 0


# --------------------------------------------------------------------------- bench

def _register_bench():
    from .bench import figure

    @figure("dds")
    def _dds(model, quick: bool) -> dict:
        """The node graph as four rclpy processes over Fast DDS (loopback), next to the bare
        rclpy ping-pong of one JointState and one Float64MultiArray per 0.2 ms period."""
        from .ros.runtime import rclpy_importable
        if not rclpy_importable():
            return {}
        from .nodes.dds_bench import dds_bench
        return dds_bench(quick)


_register_bench()
