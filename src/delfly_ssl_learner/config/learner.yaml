# Parameters of the learner (delfly_ssl_learner learner_node): the paper's method, with the
# defaults that measured best across rooms (docs/defaults.md).
# Use: learner_node --ros-args --params-file learner.yaml
# Types are part of the contract: write floats with a decimal point (5.0, not 5).
# Settable at run time (delfly param set /learner k 3), applied to the model in use: k,
# label_weight, merge, pairing, learning_rate, learner, default_speed, max_label_distance,
# filter_time_constant, filter_follows_motion, correlation_*, heading_change_*, range_estimate,
# camera_fov, front_split, autoload, autosave*. The others are read at start (read-only).
/**/learner:
  ros__parameters:
    learner: knn_clustered        # knn_clustered | knn | knn_fifo | widrow_hoff
    k: 5                          # neighbours (paper: 5; the firmware later used 3)
    capacity: 500                 # stored points of knn_clustered / knn_fifo
    merge: ward                   # knn_clustered: ward | weighted | plain (the paper's rule)
    label_weight: 0.1             # knn_clustered: per metre of label difference in the merge
                                  # cost; 0: histograms only (docs/results.md)
    pairing: disjoint             # knn_clustered: disjoint (firmware) | sequential
    learning_rate: 0.05           # Widrow-Hoff alpha
    buffer_size: 64               # frames kept for retrograde labelling (on-board ring)
    default_speed: 0.55           # m/s, labelling speed when odometry is stale
    speed_source: odom            # odom: integrate odometry speeds | constant
    max_label_distance: 5.0       # m, labels beyond are dropped
    filter_time_constant: 0.3     # s, low-pass filter of estimates
    filter_follows_motion: true   # filtered estimate shrinks at the speed, restarts at turns
    correlation_window: 60.0      # s, running correlation vs ground_truth/range
    correlation_region: front
    heading_change_yaw: 0.2       # rad away from the straight segment = heading change
    heading_change_rate: 0.6      # rad/s (odom or cmd_vel) = heading change; above the
                                  # yaw-rate noise of straight flight (docs/results.md)
    # Which near collisions teach (a false trigger would label 64 frames wrongly by metres):
    trigger_approach_readings: 1  # finite proximity readings before one within the window
                                  # (a real obstacle is seen coming, a spike is not); 0: off
    trigger_approach_window: 0.5  # s
    trigger_max_closing_speed: 2.0  # m/s the range can fall between two readings
    trigger_doubt_distance: 0.0   # m: refused while the trained learner is sure it is this
                                  # far (0: off)
    trigger_doubt_spread: 0.5     # m: neighbours' label spread below which it is sure
    trigger_doubt_samples: 100    # training samples before its estimates count
    # The texton dictionary histograms must be made with: its fingerprint, or a dictionary
    # file whose fingerprint is read; both empty: the latched textons/dictionary announcement
    # of the histogram node (or of the MAVLink bridge for on-board histograms). Never the
    # first histogram that arrives.
    dictionary_id: ''
    dictionary_file: ''
    # Model files (both read-only after start), by default
    # <model_directory>/<vehicle>/<learner>-<dictionary>.json with vehicle = the namespace
    # (default for /); service paths are confined to <model_directory>/<vehicle>/. Every
    # graph gives its own folder (model_directory:= argument,
    # ~/.local/share/delfly_ssl/models/<graph>).
    model_directory: ~/.local/share/delfly_ssl/models
    model_file: '{vehicle}/{learner}-{dictionary}.json'
    autoload: true                # load the model when the dictionary becomes known
    lockstep: false               # the simulator's lockstep (docs/lockstep.md; tools/fly)
    autosave: true
    autosave_period: 5.0          # s (wall) after a change
    # Each region's estimate also as sensor_msgs/Range on distance/range/<region> (nav2's
    # range layer, RViz: config/nav2_range_costmap.yaml), in the frame <camera frame>_<region>
    # turned by the centre of its strip; camera_fov and front_split give the directions.
    range_outputs: true
    range_estimate: filtered      # filtered | raw
    camera_fov: 1.0471975511965976  # rad, the camera's horizontal field of view (60 deg)
    front_split: 0.5              # the histogram node's split: front = right of it
    status_period: 1.0            # s
    diagnostics_period: 1.0       # s
# The paper's settings (tools/fly --paper-defaults): every near collision teaches.
#   trigger_approach_readings: 0
#   trigger_doubt_distance: 0.0
