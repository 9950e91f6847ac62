# Learning from a recorded flight: replay an MCAP bag instead of the simulator.
#   delfly launch replay_learning.yaml bag:=/path/to/bag [rate:=4.0]
# The replay ends the graph when the bag ends (unless replay.loop is true).
description: bag replay + histogram + proximity + learner
arguments:
  bag: {default: '$(env DELFLY_REPO .)/bags/sim_flight_40s', description: 'the bag to learn from'}
  rate: {default: '1.0', description: 'playback speed factor (a number)'}
use_sim_time: true
processes:
  - name: replay
    package: delfly_sim_bridge
    executable: replay_node
    shutdown_on_exit: true
    parameters:
      use_sim_time: false   # the replay publishes /clock from bag time
      bag: $(var bag)
      rate: $(var rate)
      loop: false
  - name: histogram
    package: delfly_ssl_learner
    executable: histogram_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/histogram.yaml
  - name: proximity
    package: delfly_ssl_learner
    executable: proximity_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/proximity.yaml
  - name: learner
    package: delfly_ssl_learner
    executable: learner_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/learner.yaml
