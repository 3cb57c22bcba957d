"""uesf_sim_bridge: the MuJoCo UESF world, its episodes, the expert, and the ROS 2 bridge.

A robot seeks and follows a described person through a procedural apartment.
Subpackages, each depending only on those above it:

* ``world``  - the simulation: apartments, occupancy grids, the robot, people, the
  MuJoCo World, the lidar;
* ``task``   - what an episode is and how it is scored: specs, instructions,
  follow-only mode, metrics;
* ``expert`` - who solves it with privileged state: the expert, its follow
  planner, the camera-imitable teacher and its per-frame labels;
* ``viz``    - pictures: top-down maps, episode videos;
* ``ros``    - the ROS 2 edge: the bridge node, its plain-Python core, message
  conversions, running episodes over DDS;
* ``cli``    - the ``bench`` and ``gen_data`` commands.

``data/`` holds the test-split manifest.  Only ``ros`` imports rclpy.
"""

__all__ = ["cli", "expert", "ros", "task", "viz", "world"]
