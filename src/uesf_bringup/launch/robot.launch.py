"""The policy node alone, for a real robot on a ROS 2 Jazzy install.

    ros2 launch uesf_bringup robot.launch.py camera_topic:=/oak/rgb/image_raw \
        cmd_vel_topic:=/diff_drive_controller/cmd_vel checkpoint:=DIR [safety:=true] \
        [scan_topic:=/scan] [nav2:=true]

safety:=true puts a collision monitor fed by the robot's 2-D lidar between the
policy and the base (config/collision_monitor.yaml): ours, or with nav2:=true
Nav2's collision_monitor (a lifecycle node, started with its lifecycle manager)
with the same parameter file.  The policy then publishes /cmd_vel_in and only
the monitor publishes on cmd_vel_topic.

Parameters from config/robot.yaml (TwistStamped for ros2_control's
diff_drive_controller, conservative speed limits); the camera and the base are
remapped to the robot's topics.  Publish the instruction on /uesf/instruction
(std_msgs/String, reliable + transient local) to start an episode.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    share = os.path.join(get_package_share_directory("uesf_bringup"), "config")
    config = os.path.join(share, "robot.yaml")
    monitor_config = os.path.join(share, "collision_monitor.yaml")
    arg = LaunchConfiguration
    safety = IfCondition(arg("safety"))
    ours = IfCondition(PythonExpression(["'", arg("safety"), "' == 'true' and '", arg("nav2"),
                                         "' != 'true'"]))
    nav2 = IfCondition(PythonExpression(["'", arg("safety"), "' == 'true' and '", arg("nav2"),
                                         "' == 'true'"]))
    # robot.yaml's `stamped` (TwistStamped for diff_drive_controller) holds for the monitor too
    monitor_io = {"cmd_vel_in_topic": "/cmd_vel_in", "cmd_vel_out_topic": arg("cmd_vel_topic"),
                  "enable_stamped_cmd_vel": True, "scan.topic": arg("scan_topic")}
    return LaunchDescription([
        DeclareLaunchArgument("camera_topic", default_value="/camera/color/image_raw",
                              description="the robot's RGB image topic (sensor_msgs/Image)"),
        DeclareLaunchArgument("cmd_vel_topic", default_value="/diff_drive_controller/cmd_vel",
                              description="the base's velocity command topic"),
        DeclareLaunchArgument("checkpoint", default_value="",
                              description="policy checkpoint directory ('' = shipped default)"),
        DeclareLaunchArgument("device", default_value="auto", description="cpu, cuda or auto"),
        DeclareLaunchArgument("safety", default_value="false",
                              description="true: a collision monitor between policy and base"),
        DeclareLaunchArgument("nav2", default_value="false",
                              description="with safety: Nav2's collision_monitor instead of ours"),
        DeclareLaunchArgument("scan_topic", default_value="/scan",
                              description="the robot's 2-D lidar (sensor_msgs/LaserScan)"),
        Node(package="uesf_policy_node", executable="policy", name="uesf_policy",
             output="screen",
             parameters=[config, {"checkpoint": arg("checkpoint"), "device": arg("device")}],
             remappings=[("/camera/image_raw", arg("camera_topic")),
                         ("/cmd_vel", arg("cmd_vel_topic"))],
             condition=UnlessCondition(arg("safety"))),
        Node(package="uesf_policy_node", executable="policy", name="uesf_policy",
             output="screen",
             parameters=[config, {"checkpoint": arg("checkpoint"), "device": arg("device")}],
             remappings=[("/camera/image_raw", arg("camera_topic")),
                         ("/cmd_vel", "/cmd_vel_in")],
             condition=safety),
        Node(package="uesf_policy_node", executable="collision_monitor",
             name="collision_monitor", output="screen",
             parameters=[monitor_config, monitor_io], condition=ours),
        Node(package="nav2_collision_monitor", executable="collision_monitor",
             name="collision_monitor", output="screen",
             parameters=[monitor_config, monitor_io], condition=nav2),
        Node(package="nav2_lifecycle_manager", executable="lifecycle_manager",
             name="lifecycle_manager_collision_monitor", output="screen",
             parameters=[{"autostart": True, "node_names": ["collision_monitor"]}],
             condition=nav2),
    ])
