"""
Launch the simulated base and the trajectory node (needs ros2launch; not used by make targets).

Usage on a ROS 2 Jazzy machine::

    ros2 launch diffdrive_ros sim.launch.py
    ros2 launch diffdrive_ros sim.launch.py trajectory:=false use_sim_time:=true
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """Start base_node with config/base.yaml and trajectory_node with config/figure_eight.yaml."""
    config = os.path.join(get_package_share_directory('diffdrive_ros'), 'config')
    use_sim_time = LaunchConfiguration('use_sim_time')
    return LaunchDescription([
        DeclareLaunchArgument('use_sim_time', default_value='false'),
        DeclareLaunchArgument('trajectory', default_value='true',
                              description='Also start trajectory_node (figure-eight).'),
        DeclareLaunchArgument('namespace', default_value=''),
        Node(package='diffdrive_ros', executable='base_node', name='base_node',
             namespace=LaunchConfiguration('namespace'), output='screen',
             parameters=[os.path.join(config, 'base.yaml'), {'use_sim_time': use_sim_time}]),
        Node(package='diffdrive_ros', executable='trajectory_node', name='trajectory_node',
             namespace=LaunchConfiguration('namespace'), output='screen',
             condition=IfCondition(LaunchConfiguration('trajectory')),
             parameters=[os.path.join(config, 'figure_eight.yaml'),
                         {'use_sim_time': use_sim_time}]),
    ])
