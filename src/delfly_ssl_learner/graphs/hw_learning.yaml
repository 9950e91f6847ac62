# Learning on the real DelFly: the MAVLink bridge is the source of images and ranges.
#   delfly launch hw_learning.yaml --set bridge.link=udpin:0.0.0.0:14550
description: MAVLink bridge + histogram + proximity + learner + avoidance
use_sim_time: false
processes:
  - name: bridge
    package: delfly_hw_bridge
    executable: mavlink_bridge_node
    parameters:
      link: udpin:0.0.0.0:14550
  - name: histogram
    package: delfly_ssl_learner
    executable: histogram_node
  - name: proximity
    package: delfly_ssl_learner
    executable: proximity_node
  - name: learner
    package: delfly_ssl_learner
    executable: learner_node
    respawn: true
    respawn_delay: 1.0
    respawn_max: 5
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
