"""The ROS 2 edge of the simulator.

* ``bridge_node`` - ``BridgeNode`` and ``main`` (``ros2 run uesf_sim_bridge bridge``);
* ``bridge_core`` - the node's plain-Python logic: ``BridgeConfig``, episode
  selection, ``CommandWatchdog``, the episode runner (no rclpy);
* ``conversions`` - numpy / dataclass <-> ROS message conversions;
* ``ros_runner``  - ``run_episodes_ros``: ``bench --ros`` over real nodes and DDS.

Importing this package imports no ROS module; ``bridge_node`` and
``conversions`` do.
"""

__all__ = ["bridge_core", "bridge_node", "conversions", "ros_runner"]
