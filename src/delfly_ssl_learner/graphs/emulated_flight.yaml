# The whole hardware path without hardware: the DelFly emulator (autopilot + camera board over
# MAVLink, a plain process) talks to the MAVLink bridge, which feeds the learning nodes.
#   delfly launch emulated_flight.yaml [--duration 120]
description: DelFly emulator + MAVLink bridge + histogram + proximity + learner + avoidance
use_sim_time: false
processes:
  - name: emulator
    command:
      - $(exec delfly_hw_bridge delfly_emulator)
      - --link
      - udpout:127.0.0.1:14550
      - --rate
      - '10'
  - name: bridge
    package: delfly_hw_bridge
    executable: mavlink_bridge_node
    parameters:
      link: udpin:127.0.0.1:14550
  - name: histogram
    package: delfly_ssl_learner
    executable: histogram_node
  - name: proximity
    package: delfly_ssl_learner
    executable: proximity_node
  - name: learner
    package: delfly_ssl_learner
    executable: learner_node
  - name: avoidance
    package: delfly_ssl_learner
    executable: avoidance_node
