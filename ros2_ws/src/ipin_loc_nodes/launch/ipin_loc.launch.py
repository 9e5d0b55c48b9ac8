"""Launch the ipin-loc graph: `ros2 launch ipin_loc_nodes ipin_loc.launch.py model_dir:=DIR`.

For a full ROS 2 install (launch and the ros2 CLI are not on PyPI); `ipin-loc graph --model DIR`
does the same without them. Each node reads its parameter file from config/ first, then the
arguments below (so model_dir, qos and use_sim_time win over the file).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ipin_loc_msgs_py.topics import NODES


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory('ipin_loc_nodes')
    arguments = {'model_dir': LaunchConfiguration('model_dir'),
                 'qos': LaunchConfiguration('qos'),
                 'use_sim_time': LaunchConfiguration('use_sim_time')}
    actions = [
        DeclareLaunchArgument('model_dir', description='Trained model directory (ipin-loc '
                              'train output); every node reads it.'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='Namespace of every node and topic (one per phone, '
                              'e.g. phone_07: /phone_07/imu ...).'),
        DeclareLaunchArgument('qos', default_value='live',
                              description="QoS mode of every node: 'live' (sensor drivers, "
                              "RViz) or 'replay' (lossless, for a player at any speed)."),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description="true: the nodes' clock follows /clock (log time "
                              'from the player); computations use header stamps either way.'),
    ]
    for name in NODES:
        actions.append(Node(
            package='ipin_loc_nodes', executable=name, name=name,
            namespace=LaunchConfiguration('namespace'), output='screen', emulate_tty=True,
            parameters=[os.path.join(share, 'config', f'{name}.yaml'), arguments]))
    return LaunchDescription(actions)
