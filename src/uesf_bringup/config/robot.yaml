# uesf_policy parameters on a real robot (launch/robot.launch.py).
uesf_policy:
  ros__parameters:
    use_sim_time: false
    checkpoint: ""
    device: auto
    control_rate_hz: 10.0
    image_timeout_s: 0.5
    # ros2_control's diff_drive_controller in Jazzy takes only TwistStamped.
    stamped: true
    frame_id: base_link
    max_linear: 0.5         # start slow on hardware; the spec's limit is 1.2
    max_angular: 1.0
