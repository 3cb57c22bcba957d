# The collision monitor between the policy and the base (docs/safety.md), for
# both `ros2 run uesf_policy_node collision_monitor` and Nav2's
# collision_monitor (same node name, same parameter names).  Zones are in
# base_link (x forward, y left); the robot is a 0.25 m radius disc.
collision_monitor:
  ros__parameters:
    base_frame_id: "base_link"
    odom_frame_id: "odom"                 # Nav2 only
    cmd_vel_in_topic: "cmd_vel_in"        # the policy is remapped here (safety:=true)
    cmd_vel_out_topic: "cmd_vel"
    state_topic: "collision_monitor_state"
    enable_stamped_cmd_vel: false
    transform_tolerance: 0.1              # Nav2 only
    source_timeout: 0.5                   # s: a scan older than this stops the base
    base_shift_correction: true           # Nav2 only
    stop_pub_timeout: 2.0                 # Nav2 only
    cmd_vel_in_timeout: 0.5               # ours only: no input this long -> hold zero
    ignore_receding: true                 # ours only: turning in place / backing away pass
    polygons: ["PolygonStop", "PolygonSlow", "FootprintApproach"]
    # Obstacle points within 8 cm of the bumper, in the robot's width: stop.
    PolygonStop:
      type: "polygon"
      points: "[[0.33, 0.2], [0.33, -0.2], [0.0, -0.2], [0.0, 0.2]]"
      action_type: "stop"
      min_points: 3
      visualize: false
      polygon_pub_topic: "polygon_stop"
      enabled: true
    # Within 25 cm of the bumper: 70 % speed.
    PolygonSlow:
      type: "polygon"
      points: "[[0.5, 0.22], [0.5, -0.22], [0.0, -0.22], [0.0, 0.22]]"
      action_type: "slowdown"
      slowdown_ratio: 0.7
      min_points: 3
      visualize: false
      polygon_pub_topic: "polygon_slowdown"
      enabled: true
    # The footprint (the 0.25 m base) kept 0.5 s of travel from any obstacle ahead.
    FootprintApproach:
      type: "circle"
      radius: 0.25
      action_type: "approach"
      time_before_collision: 0.5
      simulation_time_step: 0.1
      min_points: 3
      visualize: false
      enabled: true
    observation_sources: ["scan"]
    scan:
      type: "scan"
      topic: "/scan"
      enabled: true
