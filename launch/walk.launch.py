"""Launch the vla_biped node graph on ROS 2 Jazzy and record it.

    ros2 launch vla_biped walk.launch.py [params_file:=...] [bag:=walk_bag] [duration_s:=30.0]
        [case:=4]

Starts the plant, vision and controller nodes (parameters from ``params_file``, default the
package's config/params.yaml), robot_state_publisher with the URDF of
``biped_sim.urdf.urdf_string`` (the pelvis-rooted robot of /joint_states), and
``ros2 bag record -s mcap --use-sim-time`` of every topic of the table in
``vla_biped.nodes.topics``.  When the plant ends the run it exits and the launch shuts down
(the recorder gets SIGINT and finishes the bag).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, ExecuteProcess, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from biped_sim.model import load as load_model
from vla_biped.nodes.topics import TOPICS
from biped_sim.urdf import urdf_string

PACKAGE = 'vla_biped'


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    params_file = LaunchConfiguration('params_file')
    duration = LaunchConfiguration('duration_s')
    case = LaunchConfiguration('case')
    bag = LaunchConfiguration('bag')
    sim_time = {'use_sim_time': True}
    # the start handshake cannot wait for rosbag2's recorder (it is not the recorder node);
    # `ros2 bag record` is started first and subscribes while the nodes load
    no_recorder = {'wait_for': ['controller', 'vision']}

    # the plant is the clock's source: its node keeps use_sim_time false whatever it is given
    plant = Node(package=PACKAGE, executable='plant', name='plant', output='screen',
                 parameters=[params_file, no_recorder,
                             {'duration_s': ParameterValue(duration, value_type=float)}])
    vision = Node(package=PACKAGE, executable='vision', name='vision', output='screen',
                  parameters=[params_file, sim_time, no_recorder])
    controller = Node(package=PACKAGE, executable='controller', name='controller',
                      output='screen',
                      parameters=[params_file, sim_time, no_recorder,
                                  {'case': ParameterValue(case, value_type=int)}])
    robot_state_publisher = Node(
        package='robot_state_publisher', executable='robot_state_publisher',
        name='robot_state_publisher', output='screen',
        parameters=[params_file, sim_time, {'robot_description': urdf_string(load_model())}])
    record = ExecuteProcess(
        cmd=['ros2', 'bag', 'record', '-s', 'mcap', '--use-sim-time', '-o', bag,
             *[t.name for t in TOPICS]],
        output='screen')
    end_with_plant = RegisterEventHandler(OnProcessExit(
        target_action=plant,
        on_exit=[EmitEvent(event=Shutdown(reason='the plant ended the run'))]))

    return LaunchDescription([
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'params.yaml'),
                              description='ROS 2 parameters file of the nodes'),
        DeclareLaunchArgument('duration_s', default_value='30.0',
                              description='simulated seconds of the run'),
        DeclareLaunchArgument('case', default_value='4', description='paper case 1-5'),
        DeclareLaunchArgument('bag', default_value='walk_bag',
                              description='output bag directory (must not exist)'),
        record,
        robot_state_publisher,
        vision,
        controller,
        plant,
        end_with_plant,
    ])
