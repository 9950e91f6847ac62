# Learning from a recorded flight: replay an MCAP bag instead of the simulator.
#   delfly launch replay_learning.yaml bag:=/path/to/bag [rate:=4.0] [topics:=[all]]
# Only the inputs are played by default (camera, range sensor, odometry, ground truth; /clock
# comes from the bag's time): the recorded histograms, near collisions and estimates of a
# flight are what this graph's nodes make again, and played too they would be learned twice.
# The replay says what it left out. The replay ends the graph when the bag ends (unless
# replay.loop is true).
description: bag replay + histogram + proximity + learner
arguments:
  bag: {default: '$(env DELFLY_REPO .)/bags/sim_flight_40s', description: 'the bag to learn from'}
  rate: {default: '1.0', description: 'playback speed factor (a number)'}
  topics:
    default: '[camera/image_raw, proximity, odom, ground_truth/range, ground_truth/odom]'
    description: "the recorded topics to play: the inputs (and ground truth, for the learner's correlation); [all]: every one"
  model_directory:
    default: '~/.local/share/delfly_ssl/models/replay_learning'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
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
      topics: $(var topics)
      # A bag without its camera and range sensor cannot be learned from: refused at start.
      required_topics: [camera/image_raw, proximity]
      # Play once the histogram, proximity and learner nodes are up and matched (each
      # subscribes to some of these), so the flight's first messages are not lost to a slow
      # start.
      wait_for_subscribers: [camera/image_raw, proximity, odom, near_collision]
      # What this graph's nodes publish themselves: played from the bag too, every near
      # collision would be learned twice (a WARN names each one played).
      derived_topics: [textons/histograms, textons/dictionary, near_collision, distance/estimates,
                       learner/status, distance/range/full, distance/range/front,
                       distance/range/left]
  - name: histogram
    package: delfly_ssl_learner
    executable: histogram_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/histogram.yaml
      - dictionary_directory: $(var dictionary_directory)
  - name: proximity
    package: delfly_ssl_learner
    executable: proximity_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/proximity.yaml
  - name: learner
    package: delfly_ssl_learner
    executable: learner_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/learner.yaml
      - model_directory: $(var model_directory)
