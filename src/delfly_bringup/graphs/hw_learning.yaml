# Learning on the real DelFly: the MAVLink bridge is the source of images and ranges.
#   delfly launch hw_learning.yaml link:=udpin:0.0.0.0:14550 [namespace:=delfly1]
description: MAVLink bridge + histogram + proximity + learner + avoidance
arguments:
  namespace: {default: '', description: 'namespace of every node (empty: none)'}
  link:
    default: 'udpin:0.0.0.0:14550'
    description: "the radio's address, or serial:/dev/ttyUSB0:921600"
  model_directory:
    default: '~/.local/share/delfly_ssl/models/hw_learning'
    description: "this graph's own models folder, <this>/<vehicle>/: no other graph loads or overwrites them"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'the in-flight texton dictionary, <this>/<vehicle>/textons_in_flight.json'
namespace: $(var namespace)
use_sim_time: false
processes:
  - name: mavlink_bridge       # the node name bridge.yaml is written for
    package: delfly_hw_bridge
    executable: mavlink_bridge_node
    parameters:
      - $(find-pkg-share delfly_hw_bridge)/config/bridge.yaml
      - link: $(var link)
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
    respawn: true
    respawn_delay: 1.0
    respawn_max: 5
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: $(find-pkg-share delfly_ssl_learner)/config/avoidance.yaml
