"""The policy node alone, for a real robot on a ROS 2 Jazzy install.

    ros2 launch uesf_bringup robot.launch.py camera_topic:=/oak/rgb/image_raw \
        cmd_vel_topic:=/diff_drive_controller/cmd_vel checkpoint:=DIR

Parameters from config/robot.yaml (TwistStamped for ros2_control's
diff_drive_controller, conservative speed limits); the camera and the base are
remapped to the robot's topics.  Publish the instruction on /uesf/instruction
(std_msgs/String, reliable + transient local) to start an episode.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("uesf_bringup"), "config", "robot.yaml")
    arg = LaunchConfiguration
    return LaunchDescription([
        DeclareLaunchArgument("camera_topic", default_value="/camera/color/image_raw",
                              description="the robot's RGB image topic (sensor_msgs/Image)"),
        DeclareLaunchArgument("cmd_vel_topic", default_value="/diff_drive_controller/cmd_vel",
                              description="the base's velocity command topic"),
        DeclareLaunchArgument("checkpoint", default_value="",
                              description="policy checkpoint directory ('' = shipped default)"),
        DeclareLaunchArgument("device", default_value="auto", description="cpu, cuda or auto"),
        Node(package="uesf_policy_node", executable="policy", name="uesf_policy",
             output="screen",
             parameters=[config, {"checkpoint": arg("checkpoint"), "device": arg("device")}],
             remappings=[("/camera/image_raw", arg("camera_topic")),
                         ("/cmd_vel", arg("cmd_vel_topic"))]),
    ])
