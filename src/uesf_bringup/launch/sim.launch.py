"""Simulated loop for a ROS 2 Jazzy install: bridge + policy node (+ recorder).

    ros2 launch uesf_bringup sim.launch.py [record:=DIR] [checkpoint:=DIR] \
        [split:=test] [setting:=single] [num_episodes:=1] [mode:=lockstep] [safety:=true]

safety:=true remaps the policy's /cmd_vel to /cmd_vel_in and starts the collision
monitor (config/collision_monitor.yaml), which then alone publishes /cmd_vel.

The same processes and config/*.yaml as `ros2 run uesf_bringup sim` (which is
what runs on machines without the launch package); sim also prints the metrics.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition, UnlessCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("uesf_bringup"), "config")
    arg = LaunchConfiguration
    args = [
        DeclareLaunchArgument("checkpoint", default_value="",
                              description="policy checkpoint directory ('' = shipped default)"),
        DeclareLaunchArgument("record", default_value="",
                              description="record a bag per episode into this folder ('' = off)"),
        DeclareLaunchArgument("split", default_value="test"),
        DeclareLaunchArgument("setting", default_value="single"),
        DeclareLaunchArgument("num_episodes", default_value="1"),
        DeclareLaunchArgument("mode", default_value="lockstep",
                              description="lockstep (deterministic) or realtime"),
        DeclareLaunchArgument("safety", default_value="false",
                              description="true: the collision monitor between policy and base"),
    ]
    safety = IfCondition(arg("safety"))
    bridge = Node(
        package="uesf_sim_bridge", executable="bridge", name="uesf_sim_bridge", output="screen",
        parameters=[os.path.join(config, "bridge.yaml"),
                    {"split": arg("split"), "setting": arg("setting"),
                     "num_episodes": arg("num_episodes"), "mode": arg("mode")}])
    policy_params = [os.path.join(config, "policy.yaml"), {"checkpoint": arg("checkpoint")}]
    policy = Node(
        package="uesf_policy_node", executable="policy", name="uesf_policy", output="screen",
        parameters=policy_params, condition=UnlessCondition(arg("safety")))
    # safety: the same policy, remapped to the monitor's input; the monitor drives the base
    policy_safe = Node(
        package="uesf_policy_node", executable="policy", name="uesf_policy", output="screen",
        parameters=policy_params, remappings=[("/cmd_vel", "/cmd_vel_in")], condition=safety)
    monitor = Node(
        package="uesf_policy_node", executable="collision_monitor", name="collision_monitor",
        output="screen", condition=safety,
        parameters=[os.path.join(config, "collision_monitor.yaml"), {"use_sim_time": True}])
    recorder = Node(
        package="uesf_bringup", executable="record", name="uesf_recorder", output="screen",
        arguments=["--out", arg("record"), "--split-on-episode"],
        parameters=[os.path.join(config, "record.yaml")],
        condition=IfCondition(PythonExpression(["'", arg("record"), "' != ''"])))
    # The bridge exits after the last episode: end the launch with it.
    stop_when_done = RegisterEventHandler(OnProcessExit(
        target_action=bridge, on_exit=[EmitEvent(event=Shutdown(reason="episodes done"))]))
    return LaunchDescription([*args, recorder, monitor, policy, policy_safe, bridge,
                              stop_when_done])
