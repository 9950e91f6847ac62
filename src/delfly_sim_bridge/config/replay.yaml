# Parameters of the bag player (delfly_sim_bridge replay_node), with their defaults; all are
# read at start. test/test_config_files.py keeps this file equal to the node's table.
# Use: replay_node --ros-args --params-file replay.yaml -p bag:=<bag>   (or `delfly bag play`)
/**:
  ros__parameters:
    bag: ''                       # rosbag2 MCAP directory or .mcap file (required)
    rate: 1.0                     # playback speed factor (> 0)
    loop: false                   # start over at the end (/clock jumps back)
    start_offset: 0.0             # s of the bag to skip
    delay: 0.0                    # wall s to wait before playing (subscribers match)
    topics: ['']                  # recorded topics to play; [''] or [all]: all
    required_topics: ['']         # the bag must have these (refused at start); ['']: none
    derived_topics: ['']          # topics the graph makes itself: each one played is a WARN
    wait_for_subscribers: ['']    # play once each of these has a subscriber; ['']: at once
    wait_timeout: 30.0            # wall s to wait for them, then play anyway with a WARN
    remap: ['']                   # 'from:=to' topic remappings
    publish_clock: true           # /clock from bag time
