# Every parameter of mavlink_bridge_node with its default (delfly_hw_bridge/parameters.py).
#   delfly run delfly_hw_bridge mavlink_bridge_node --ros-args --params-file config/bridge.yaml
# The top-level key matches the node name under any namespace (/**).
/**:
  mavlink_bridge:
    ros__parameters:
      # -- link (read-only: fixed at start) --------------------------------------------------
      link: udpin:0.0.0.0:14550        # udpin:H:P | udpout:H:P | udp:LH:LP:RH:RP | tcp:H:P | serial:DEV:BAUD
      system_id: 255                   # our MAVLink system id (a GCS)
      component_id: 190                # our MAVLink component id
      target_system: 1                 # the vehicle; frames of other systems are counted and ignored
      heartbeat_component: 1           # whose HEARTBEAT supervises the link (0: any component)
      heartbeat_timeout: 2.0           # s without heartbeat until the link is declared lost
      reconnect_interval: 1.0          # s between re-open / re-bind / re-connect attempts
      signing_key_file: ''             # 32 raw bytes or 64 hex chars, mode 0600; '' = no signing
      signing_link_id: 0               # link id in our outbound signatures
      # -- commanding (read-only) ------------------------------------------------------------
      command_mode: manual_control     # manual_control | attitude_target
      command_rate_hz: 20.0            # setpoint rate while cmd_vel is fresh
      # -- command limits (changeable at run time, validated) --------------------------------
      min_linear_x: 0.0                # m/s (the DelFly cannot reverse)
      max_linear_x: 1.0                # m/s, full stick / max_pitch here
      max_angular_z: 1.5               # rad/s, full yaw stick
      max_linear_accel: 2.0            # m/s^2 slew limit
      max_angular_accel: 6.0           # rad/s^2 slew limit
      cmd_timeout: 0.5                 # s: older cmd_vel is stale -> safe stop, then silence
      hover_thrust: 0.5                # 0..1, sent with every setpoint and the safe stop
      max_pitch: 0.35                  # rad nose-down at max_linear_x (attitude_target)
      stop_repeats: 5                  # neutral setpoints sent on a safe stop
      # -- frames ----------------------------------------------------------------------------
      camera_frame_id: camera
      proximity_frame_id: proximity
      odom_frame_id: odom              # ENU
      base_frame_id: base_link         # FLU
      proximity_fov: 0.17              # rad, when DISTANCE_SENSOR reports no horizontal_fov
      # -- on-board histograms and odometry (read-only) --------------------------------------
      dictionary_file: ''              # texton dictionary the camera board uses (fingerprint + bins)
      dictionary_id: ''                # expected fingerprint when no file; '' = trust the board's
      announce_period: 5.0             # s between repeats of the latched dictionary (0: once)
      histogram_regions: [full, front, left]
      odom_fallback_after: 1.0         # s without LOCAL_POSITION_NED -> VFR_HUD, then ATTITUDE
      stamp_source: vehicle            # vehicle (time_boot_ms mapped to ROS time) | arrival
      image_timeout: 1.0               # s: an unfinished image transfer is dropped
