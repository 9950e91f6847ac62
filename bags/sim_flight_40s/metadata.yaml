rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  relative_file_paths:
  - sim_flight_40s.mcap
  duration:
    nanoseconds: 39900000000
  starting_time:
    nanoseconds_since_epoch: 100000000
  message_count: 2000
  topics_with_message_count:
  - topic_metadata:
      name: /camera/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 400
  - topic_metadata:
      name: /proximity
      type: sensor_msgs/msg/Range
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a
    message_count: 400
  - topic_metadata:
      name: /odom
      type: nav_msgs/msg/Odometry
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
    message_count: 400
  - topic_metadata:
      name: /ground_truth/range
      type: sensor_msgs/msg/Range
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a
    message_count: 400
  - topic_metadata:
      name: /ground_truth/odom
      type: nav_msgs/msg/Odometry
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
    message_count: 400
  compression_format: ''
  compression_mode: ''
  files:
  - path: sim_flight_40s.mcap
    starting_time:
      nanoseconds_since_epoch: 100000000
    duration:
      nanoseconds: 39900000000
    message_count: 2000
  custom_data: null
  ros_distro: jazzy
