"""The ROS 2 node graph of the stack: plant, vision, controller and recorder nodes.

Written once against :class:`vla_biped.ros.runtime.NodeBase`, each node runs as its own
rclpy process (``biped launch``, ``ros2 run vla_biped plant`` ...,
``ros2 launch vla_biped walk.launch.py``) and, for the fast in-process path of ``biped
walk``, all in one process on the embedded lockstep runtime (:mod:`vla_biped.nodes.graph`),
which writes the same bag.

Modules: ``topics`` (the topic table, as data; ``docs/topics.md`` is generated from it),
``plant_node``, ``vision_node``, ``controller_node``, ``recorder_node`` (the nodes and their
``main()`` entry points), ``handshake`` (the start handshake on rclpy), ``launcher`` (``biped
launch``: the nodes as processes), ``dds_bench`` (real-DDS speed and its ping-pong baseline),
``graph`` (the embedded graph runner :func:`~vla_biped.nodes.graph.run_graph` and its
robot_state_publisher stand-in), ``wire`` (fast message building and CDR).
"""
