# uesf_policy parameters for `ros2 run uesf_bringup sim` and the launch files.
uesf_policy:
  ros__parameters:
    # Simulation: the bridge publishes /clock from physics time.
    use_sim_time: true
    checkpoint: ""          # "" = the shipped default checkpoint
    device: cpu
    control_rate_hz: 10.0   # = 1 / dt of the checkpoint
    image_timeout_s: 0.5
    stamped: false
    frame_id: base_link
