# The learning nodes alone, on your robot's own topics: histogram, proximity and learner (no
# simulator, no bridge, no controller: your robot drives itself). README "Your own robot".
#   delfly launch learning_only image:=/front_camera/image_raw range:=/sonar odom:=/wheel_odom
#   delfly launch learning_only --show-args
# Inputs: a camera (sensor_msgs/Image rgb8, bgr8 or mono8, any size), a range sensor that
# reads the distance ahead at close range (sensor_msgs/Range, REP-117: +inf when nothing is in
# range) and, optionally, odometry (nav_msgs/Odometry: speeds for the labels, heading changes).
# Outputs, in the graph's namespace: distance/estimates (delfly_ssl_msgs/DistanceEstimateArray),
# distance/range/<region> (sensor_msgs/Range, for nav2 and RViz), learner/status,
# near_collision, textons/dictionary, diagnostics.
description: histogram + proximity + learner on your robot's camera, range sensor and odometry
arguments:
  namespace: {default: '', description: 'namespace of every node, and the vehicle name of its models'}
  image: {default: 'camera/image_raw', description: 'your camera topic (sensor_msgs/Image)'}
  range: {default: 'proximity', description: 'your range sensor topic (sensor_msgs/Range)'}
  odom: {default: 'odom', description: 'your odometry topic (nav_msgs/Odometry); optional'}
  cmd_vel: {default: 'cmd_vel', description: 'velocity commands (turns count as heading changes)'}
  truth:
    default: 'ground_truth/range'
    description: 'a range topic to score the estimates against (learner/status correlation); your range sensor will do'
  trigger_distance:
    default: '0.5'
    description: 'm: a range reading at or below this is a near collision (the learning moment)'
  regions:
    default: '[full, front, left]'
    description: 'image regions to estimate for: full, front (right of camera_split), left; [full] for a camera looking straight ahead'
  camera_split:
    default: '0.5'
    description: 'fraction of the image width where left ends and front begins (the DelFly: camera yawed 15 deg left, front = right half)'
  camera_fov:
    default: '1.0471975511965976'
    description: "rad, the camera's horizontal field of view (the Range outputs' cones; 60 deg)"
  use_sim_time: {default: 'false', description: 'true when your robot runs in a simulator with /clock'}
  model_directory:
    default: '~/.local/share/delfly_ssl/models/learning_only'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
namespace: $(var namespace)
processes:
  - name: histogram
    package: delfly_ssl_learner
    executable: histogram_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/histogram.yaml
      - dictionary_directory: $(var dictionary_directory)
        regions: $(var regions)
        front_split: $(var camera_split)
        use_sim_time: $(var use_sim_time)
    remappings: {camera/image_raw: $(var image)}
  - name: proximity
    package: delfly_ssl_learner
    executable: proximity_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/proximity.yaml
      - trigger_distance: $(var trigger_distance)
        use_sim_time: $(var use_sim_time)
    remappings: {proximity: $(var range), odom: $(var odom)}
  - name: learner
    package: delfly_ssl_learner
    executable: learner_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/learner.yaml
      - model_directory: $(var model_directory)
        front_split: $(var camera_split)
        camera_fov: $(var camera_fov)
        use_sim_time: $(var use_sim_time)
    remappings:
      odom: $(var odom)
      cmd_vel: $(var cmd_vel)
      ground_truth/range: $(var truth)
    respawn: true           # a killed learner restarts from its autosave
    respawn_delay: 1.0
    respawn_max: 5
