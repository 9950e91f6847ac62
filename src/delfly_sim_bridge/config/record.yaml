# Parameters of the recorder (delfly_sim_bridge record_node), with their defaults; all are read
# at start. test/test_config_files.py keeps this file equal to the node's table.
# Use: record_node --ros-args --params-file record.yaml -p output:=<dir> -p topics:=[odom]
/**:
  ros__parameters:
    output: ''                    # new bag directory, must not exist (required)
    topics: ['']                  # topics to record (relative names resolve in the namespace)
    all_topics: false             # every topic (hidden ones excepted), like ros2 bag record -a
    regex: ''                     # the topics whose name matches this regex
    exclude_regex: ''             # leave out the topics whose name matches
    compression: zstd             # chunk compression: zstd, lz4 or none
    max_bag_size: 0               # bytes per file before a split; 0: never
    max_bag_duration: 0.0         # s per file before a split; 0: never
