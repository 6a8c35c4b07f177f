<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vla_biped</name>
  <version>0.1.0</version>
  <description>
    Simulation of a humanoid biped walking with visual-lifting feedback and
    swinging feedforward (dynamics, control and vision, with ROS 2 nodes).
  </description>
  <maintainer email="maintainers@example.com">vla_biped maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- ROS 2 (Jazzy) runtime -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2bag</exec_depend>
  <exec_depend>rosbag2_storage_mcap</exec_depend>

  <!-- Python libraries with rosdep keys (rosdistro rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- python3-numba is defined for debian/ubuntu only. -->
  <exec_depend>python3-numba</exec_depend>
  <!-- rosbags has only a pip key: rosdep installs it with pip. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!--
    No rosdep key exists for these; they are installed by pip from
    requirements.txt (pip install -r requirements.txt):
      mcap (the Python MCAP reader/writer), cma (CMA-ES), llvmlite (numba's).
  -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
