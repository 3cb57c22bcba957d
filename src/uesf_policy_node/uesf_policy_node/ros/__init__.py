"""The ROS 2 edge of the policy package (../shared/spec/ros-interfaces.md).

* ``node``                   - ``ros2 run uesf_policy_node policy``;
* ``collision_monitor_node`` - ``ros2 run uesf_policy_node collision_monitor``;
* ``ros_main``               - the entry point both share (executor, signals, clean stop).

The only subpackage that imports rclpy.
"""

__all__ = ["collision_monitor_node", "node", "ros_main"]
