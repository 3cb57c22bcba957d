# uesf_recorder parameters for `ros2 run uesf_bringup sim --record DIR`.
uesf_recorder:
  ros__parameters:
    # Bag timestamps are wall receive times: they never run backwards, also
    # when the bridge restarts physics time for the next episode.  Sim time
    # is in the recorded /clock and in every header stamp.
    use_sim_time: false
    queue_mb: 256
    flush_interval_s: 1.0
    # Rendered frames compress ~25x: a minute of 128x128 episode ~1 MB instead of ~30.
    compression: zstd
