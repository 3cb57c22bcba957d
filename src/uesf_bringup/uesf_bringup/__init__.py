"""uesf_bringup: configs, launch files, the bag tools, the simulated loop and the demo.

Subpackages and modules, each depending only on those above it:

* ``topics``      - the episode topic set of the spec as data: names, message types, QoS classes;
* ``bags``        - rosbag2 (MCAP) bags: writing, reading, recovery, the threaded recorder, and
  the ``record``, ``replay``, ``replay_check`` and ``bag_recover`` tools;
* ``camera_clip`` - a synthetic camera clip over DDS, the input of ``demo --clip``;
* ``sim``         - ``ros2 run uesf_bringup sim``: recorder, policy node and bridge as processes,
  a bag per episode;
* ``episode_trace`` - an episode's bag as arrays, its video and the router-weight plot;
* ``demo``        - ``ros2 run uesf_bringup demo`` (``make demo``): one simulated test episode
  through ``sim``, then ``episode_trace``'s pictures (``--clip``: the policy node on a
  synthetic camera clip).

``config/`` holds the nodes' parameter files, ``launch/`` the launch files for a
ROS 2 install, ``bin/ros2`` the minimal ``ros2`` (``run`` only).  ``topics`` and
the bag library (``bags`` less its tools) never import rclpy.
"""

__all__ = ["bags", "camera_clip", "demo", "episode_trace", "sim", "topics"]
