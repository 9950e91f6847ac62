# A worked example: nav2's local costmap marking obstacles from the learner's estimates.
#
# The learner publishes each image region's estimate as sensor_msgs/Range on
# distance/range/<region> (learner.yaml: range_outputs), in the frame <camera frame>_<region>,
# with the strip's field of view and max_range = max_label_distance; nav2's RangeSensorLayer
# marks the cone of a reading and clears it at max_range. Load it into nav2's costmap (on a
# full ROS install with nav2):
#
#   ros2 launch nav2_bringup navigation_launch.py params_file:=nav2_range_costmap.yaml
#
# or merge the local_costmap block into your own nav2 params file. The topics below are
# relative: give the costmap the learner's namespace (a rover with namespace:=rover1 has them
# under /rover1/). src/delfly_ssl_learner/test/test_range_outputs.py parses this file against what a running
# learner publishes: the topics, their type, the frames and their fields of view.
#
# The Range frames must be in TF. Each is the camera frame turned about z by the centre of its
# strip (left positive, REP-103); for the DelFly's split (front_split 0.5, 60 degree lens:
# learner.yaml camera_fov) they are listed under region_frames at the end of this file (the
# learner also logs them at start). Publish them beside your robot's description, e.g.
#
#   ros2 run tf2_ros static_transform_publisher --frame-id camera --child-frame-id camera_front \
#       --yaw -0.28103
#   ros2 run tf2_ros static_transform_publisher --frame-id camera --child-frame-id camera_left \
#       --yaw 0.28103
#
# (the DelFly's camera frame is itself yawed 15 degrees left of base_link, so camera_front
# looks about straight ahead). A rover whose camera looks straight ahead uses regions [full]
# (the learning_only graph's regions:= argument) and one frame, camera_full, with yaw 0.
local_costmap:
  local_costmap:
    ros__parameters:
      global_frame: odom
      robot_base_frame: base_link
      update_frequency: 5.0
      publish_frequency: 2.0
      rolling_window: true
      width: 6
      height: 6
      resolution: 0.05
      plugins: [range_layer, inflation_layer]
      range_layer:
        plugin: nav2_costmap_2d::RangeSensorLayer
        enabled: true
        # One Range topic per region the costmap should mark from (full overlaps the two
        # halves, so it is left out here).
        topics: [distance/range/front, distance/range/left]
        input_sensor_type: VARIABLE   # min_range 0 < max_range: a variable-range sensor
        clear_on_max_reading: true    # an estimate at max_label_distance: nothing in the cone
        phi: 1.2                      # the cone's fall-off, nav2's default
        inflate_cone: 1.0
        no_readings_timeout: 2.0      # s; the learner publishes at the camera's rate
        clear_threshold: 0.2
        mark_threshold: 0.8
      inflation_layer:
        plugin: nav2_costmap_2d::InflationLayer
        inflation_radius: 0.3
        cost_scaling_factor: 3.0
# Not nav2's: the frames the learner's Range messages carry, as static transforms from the
# camera frame (yaw in rad), for the DelFly's split; the test checks them against the learner.
region_frames:
  camera_front: {parent: camera, yaw: -0.28103, field_of_view: 0.52360}
  camera_left: {parent: camera, yaw: 0.28103, field_of_view: 0.52360}
