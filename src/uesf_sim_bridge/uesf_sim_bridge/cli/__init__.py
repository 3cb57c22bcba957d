"""The commands (``ros2 run uesf_sim_bridge NAME``, or ``python -m uesf_sim_bridge.cli.NAME``).

* ``bench``          - run the benchmark for a policy, in-process or over ROS;
* ``gen_data``       - roll out the teacher and write a training dataset;
* ``make_episodes``  - write a deterministic episode list (JSONL), or the published manifest;
* ``draw_apartment`` - a generated apartment or an episode as a top-down PNG.
"""

__all__ = ["bench", "draw_apartment", "gen_data", "make_episodes"]
