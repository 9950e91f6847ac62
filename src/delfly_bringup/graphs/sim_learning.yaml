# Simulated learning flight: textured-room simulator -> histograms -> learner -> avoidance.
#   delfly launch sim_learning.yaml [namespace:=delfly1] [rate:=2.0] [--duration 600]
#   delfly launch sim_learning.yaml --show-args
# The simulator publishes /clock and drives time; every other node runs on sim time.
# Parameter values: use the type the node declares (1.0 for a double, not 1).
description: simulator + histogram + proximity + learner + avoidance
arguments:
  namespace: {default: '', description: 'namespace of every node (empty: none)'}
  rate: {default: '1.0', description: 'simulator real-time factor (a number, e.g. 2.0)'}
  seed: {default: '1', description: 'seed of the simulated flight (an integer)'}
  model_directory:
    default: '~/.local/share/delfly_ssl/models/sim_learning'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
namespace: $(var namespace)
use_sim_time: true
processes:
  - name: sim
    package: delfly_sim_bridge
    executable: sim_node
    parameters:
      use_sim_time: false   # the simulator is the clock
      real_time_factor: $(var rate)
      seed: $(var seed)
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
    respawn: true           # a killed learner restarts from its autosave
    respawn_delay: 1.0
    respawn_max: 5
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/avoidance.yaml
