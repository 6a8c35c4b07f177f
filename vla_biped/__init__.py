"""vla_biped, the application shell of the ROS package of the same name.

Above the libraries (``biped_sim``: the physics; ``biped_control``: the controller and the
closed loop; ``biped_vision``: the camera and the head-pose estimator) it holds what runs
them as a ROS 2 stack and as a command line: ``ros`` (the node runtime on rclpy or
embedded, messages, QoS, the bag recorder), ``nodes`` (the plant, controller, vision and
recorder nodes, the graph runner and launcher), ``analysis`` (reading a bag back into a
run's summary, stability and plots), the ``biped`` CLI and ``bench``.  Imports run one
way: shell -> nodes -> control/vision -> sim (``test/test_import_graph.py``).
"""

# biped_sim points numba's on-disk cache at its keyed folder; it must be imported before
# any compiled module of this package is
import biped_sim  # noqa: F401
