"""The ROS 2 node graph of the stack: plant, vision, controller and recorder nodes.

Written once against :class:`biped_sim.ros.runtime.NodeBase`, the nodes run on rclpy
(``ros2 run vla_biped plant`` ..., ``ros2 launch vla_biped walk.launch.py``) and, where
ROS 2 is absent, all in one process on the embedded runtime (:mod:`biped_sim.nodes.graph`,
what ``biped walk`` runs), with the same topics, types and QoS.

Modules: ``topics`` (the topic table, as data; ``docs/topics.md`` is generated from it),
``plant_node``, ``vision_node``, ``controller_node``, ``recorder_node`` (the nodes and their
``main()`` entry points), ``graph`` (the embedded graph runner
:func:`~biped_sim.nodes.graph.run_graph` and a robot_state_publisher stand-in), ``wire``
(fast message building and CDR).
"""
