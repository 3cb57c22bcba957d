"""The commands (``ros2 run uesf_sim_bridge bench`` / ``gen_data``, or
``python -m uesf_sim_bridge.cli.bench`` / ``.cli.gen_data``).

* ``bench``    - run the benchmark for a policy, in-process or over ROS;
* ``gen_data`` - roll out the teacher and write a training dataset.
"""

__all__ = ["bench", "gen_data"]
