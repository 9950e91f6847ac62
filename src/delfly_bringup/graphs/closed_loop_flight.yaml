# The main job's graph: a simulated closed-loop flight with learning, recorded to MCAP.
# tools/fly (delfly_bringup.experiments.closed_loop) starts it with overrides for the
# flight length, the vision switch and the output folder, and writes the report afterwards.
#   delfly launch closed_loop_flight.yaml --set record.output=/tmp/flight1
description: simulator + learning graph + avoidance + recorder; ends with the simulated flight
arguments:
  model_directory:
    default: '~/.local/share/delfly_ssl/models/closed_loop_flight'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
use_sim_time: true
processes:
  - name: histogram               # dictionary_mode in_flight (the default): the dictionary is
    package: delfly_ssl_learner   # learned from the first 30 s of images, then histograms flow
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
    respawn: true                 # a killed learner restarts from its autosave
    respawn_delay: 1.0
    respawn_max: 3
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters:
      - $(find-pkg-share delfly_ssl_learner)/config/avoidance.yaml
      - vision_start_time: 300.0
        vision_start_reference: clock
  - name: record
    package: delfly_sim_bridge
    executable: record_node
    parameters:
      use_sim_time: false
      output: flight              # overridden by tools/fly
      topics: [camera/image_raw, proximity, odom, ground_truth/range, ground_truth/odom,
               textons/histograms, textons/dictionary, near_collision, distance/estimates,
               learner/status, cmd_vel, diagnostics]
  # The simulator starts last, so the learning nodes and the recorder are already listening.
  - name: sim
    package: delfly_sim_bridge
    executable: sim_node
    parameters:
      use_sim_time: false         # the simulator is the clock
      real_time_factor: 4.0
      max_sim_time: 600.0
      seed: 1
    shutdown_on_exit: true        # the flight is over: stop the graph
