"""Launch lagrange_feedforward_node with config/feedforward.yaml (needs a full ROS 2 install with launch_ros).

    ros2 launch lagrange_dynamics feedforward.launch.py commands_topic:=/effort_controller/commands
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory('lagrange_dynamics')
    params = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=os.path.join(share, 'config', 'feedforward.yaml'),
                              description='node parameters (ros__parameters YAML)'),
        DeclareLaunchArgument('joint_states_topic', default_value='/joint_states'),
        DeclareLaunchArgument('commands_topic', default_value='/effort_controller/commands',
                              description='the ForwardCommandController (interface_name: effort) command topic'),
        Node(
            package='lagrange_dynamics',
            executable='lagrange_feedforward_node',
            name='feedforward',
            output='screen',
            parameters=[params],
            remappings=[
                ('joint_states', LaunchConfiguration('joint_states_topic')),
                ('~/effort_commands', LaunchConfiguration('commands_topic')),
            ],
        ),
    ])
