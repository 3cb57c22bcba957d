"""The ROS 2 edge of the simulator.

* ``bridge_node`` - ``BridgeNode`` and ``main`` (``ros2 run uesf_sim_bridge bridge``);
* ``bridge_core`` - the node's plain-Python logic: ``BridgeConfig``, episode
  selection, ``CommandWatchdog``, the episode runner (no rclpy);
* ``conversions`` - numpy / dataclass <-> ROS message conversions;
* ``procs``       - ``ChildProcess``: the one helper for `ros2 run` children (no rclpy);
* ``ros_runner``  - ``EpisodeRun``, the one way to run episodes over DDS (``sim``
  drives it too), and ``run_episodes_ros``: ``bench --ros`` on it.

Importing this package imports no ROS module; ``bridge_node`` and
``conversions`` do.
"""

__all__ = ["bridge_core", "bridge_node", "conversions", "procs", "ros_runner"]
