# The whole hardware path without hardware: the DelFly emulator (autopilot + camera board over
# MAVLink, a plain process) talks to the MAVLink bridge, which feeds the learning nodes.
#   delfly launch emulated_flight.yaml [--duration 120]
description: DelFly emulator + MAVLink bridge + histogram + proximity + learner + avoidance
arguments:
  model_directory:
    default: '~/.local/share/delfly_ssl/models/emulated_flight'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
use_sim_time: false
processes:
  - name: emulator
    command:
      - $(exec delfly_bringup delfly_emulator)
      - --link
      - udpin:127.0.0.1:14555
      - --rate
      - '10'
  - name: mavlink_bridge       # the node name bridge.yaml is written for
    package: delfly_hw_bridge
    executable: mavlink_bridge_node
    parameters:
      - $(find-pkg-share delfly_hw_bridge)/config/bridge.yaml
      - link: udpout:127.0.0.1:14555   # the emulator listens there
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
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/avoidance.yaml
