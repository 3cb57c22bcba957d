# uesf_sim_bridge parameters for `ros2 run uesf_bringup sim` and launch/sim.launch.py.
# sim's command-line options (--episodes, --mode, ...) override these.
uesf_sim_bridge:
  ros__parameters:
    # lockstep: one physics step per policy command -> deterministic, as fast as the policy.
    mode: lockstep
    split: test
    setting: single
    episode_index: 0
    num_episodes: 1
    # The tiny checkpoint's input size; the policy resizes any size anyway.
    image_width: 128
    image_height: 128
    exit_on_done: true
    stamped: false
