# Parameters of the textured-room simulator (delfly_sim_bridge sim_node), with their defaults:
# every parameter the node declares (test/test_config_files.py keeps this file equal to the
# node's table; the room and camera ones are SimConfig's fields, sim/config.py).
# Use: sim_node --ros-args --params-file sim.yaml   (or `parameters:` of a graph entry)
# Types are part of the contract: write floats with a decimal point (4.0, not 4).
/**:
  ros__parameters:
    # room and camera (read at start)
    room_width: 4.0               # m (x); the paper's rooms: 4x4 and 6x6
    room_depth: 4.0               # m (y)
    room_height: 2.5              # m
    image_width: 128              # px, as the DelFly's camera board
    image_height: 96
    hfov_deg: 60.0                # horizontal field of view
    camera_yaw_offset_deg: 15.0   # camera yawed left of the flight direction (paper IV)
    camera_height: 1.0            # m above the floor
    room: ''                      # a named room (sim/rooms.py) instead of the size above
    room_file: ''                 # or a room file: size, textures, furniture (sim/room_file.py)
    texture_west: ''              # '' = default photo; skimage:NAME[#rrggbb], a file, #rrggbb
    texture_east: ''
    texture_south: ''
    texture_north: ''
    texture_floor: ''
    texture_ceiling: ''
    # flight
    speed: 0.55                   # m/s, autopilot forward speed
    frame_rate: 10.0              # frames per sim second
    proximity_max_range: 0.6      # m, IR sensor (+inf beyond, REP-117)
    autopilot_trigger_range: 0.5  # m, the autopilot turns at this proximity reading
    cmd_vel_timeout: 0.5          # sim s without cmd_vel before the autopilot flies again
    seed: 1
    # the real flights' disturbances (all 0 = off)
    altitude_std: 0.0             # m
    heading_noise_std: 0.0        # rad/sqrt(s)
    vibration_std_deg: 0.0        # per-frame camera jitter
    image_noise_std: 0.0          # grey levels
    # the troubles of a real camera and range sensor (all off; presets: sim/troubles.py,
    # `tools/fly --trouble real`)
    light_gain: 1.0               # scene brightness factor
    light_drift_std: 0.0          # slow drift of the camera gain, natural-log units
    light_drift_tau: 20.0         # s, its correlation time
    light_step_interval: 0.0      # mean s between sudden gain steps (a light switched); 0: none
    light_step_std: 0.4           # natural-log std of the level a step jumps to
    light_gradient: 0.0           # brightness falls by this fraction across the room
    light_gradient_deg: 0.0       # towards this direction, degrees from +x
    colour_temperature_k: 6500.0  # K; 6500 neutral, 3000 a lamp
    auto_exposure_tau: 0.0        # s, the camera's auto-exposure; 0: fixed exposure
    motion_blur_fraction: 0.0     # share of blurred frames
    motion_blur_px: 0.0           # longest blur streak, px
    jpeg_quality: 0               # the video link's JPEG quality, 1-100; 0: uncompressed
    speed_leg_std: 0.0            # relative speed std of each straight leg
    odometry_noise: 0.0           # relative noise of the odometry's forward speed
    range_miss_prob: 0.0          # share of approaches the range sensor misses
    range_false_rate: 0.0         # false short readings per minute
    proximity_noise_std: 0.0      # m, range sensor noise
    proximity_kind: ir            # ir (a beam), tof or ultrasonic (a cone)
    proximity_fov_deg: 10.0       # the sensor's field of view (the cone of tof/ultrasonic)
    # time
    real_time_factor: 1.0         # sim speed vs wall clock; <= 0: as fast as possible
    max_sim_time: 0.0             # s; end the flight (and the node) here; 0: never
    publish_clock: true
    lockstep: false               # step a frame only once the graph answered the last one
    lockstep_timeout: 10.0        # s (wall) to wait for that answer (docs/lockstep.md)
    # frame ids
    camera_frame: camera
    proximity_frame: proximity
    base_frame: base_link
    odom_frame: odom
    map_frame: map
