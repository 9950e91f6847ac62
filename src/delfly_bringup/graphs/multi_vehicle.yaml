# Three simulated DelFlies in one graph: delfly1, delfly2 and delfly3, each in a room of its
# own (the simulator flies one vehicle per room: paper, studio and workshop of
# delfly_sim_bridge/sim/rooms.py), each with its own histogram, proximity, learner and
# avoidance nodes under its namespace, its own in-flight dictionary and its own model file:
#   <model_directory>/delfly1/knn_clustered-<dictionary>.json, .../delfly2/..., .../delfly3/...
#   delfly launch multi_vehicle [rate:=1.0] [in_flight_seconds:=30.0] [--duration 600]
#   delfly launch multi_vehicle room2:= room_file2:=/path/my_lab.yaml   # delfly2 in a room file
#   delfly topic echo /delfly2/distance/estimates
#
# Clocks: every simulator drives the time of its own vehicle, and the three run apart (each
# starts at 0 when its process is up, and a loaded machine slows them unequally). ROS nodes
# read the absolute topic /clock, so three simulators publishing there would give every node
# three interleaved clocks that jump back and forth. Each vehicle's processes therefore remap
# `/clock` into the vehicle's namespace (-r /clock:=/delfly1/clock): the simulator publishes
# its time there and the nodes of that vehicle, on use_sim_time, read only it. A node outside
# the vehicles (a recorder, `delfly topic`) runs on wall time.
#
# Process names are unique (delfly1_learner); `node_name` keeps the ROS node names (learner)
# that the config files' `/**/learner` keys and the single-vehicle graphs use, so the nodes
# are /delfly1/learner, /delfly2/learner, ... and `--set delfly2_learner.k=3` sets one.
description: three namespaced simulated DelFlies, each with its own room, learner and model
arguments:
  rate: {default: '1.0', description: 'real-time factor of every simulator (e.g. 2.0)'}
  in_flight_seconds:
    default: '30.0'
    description: 'seconds of images each vehicle learns its dictionary from (a number)'
  model_directory:
    default: '~/.local/share/delfly_ssl/models/multi_vehicle'
    description: "the learners' models; each vehicle saves in <this>/<vehicle>/ (this graph's own folder)"
  dictionary_directory:
    default: '$(var model_directory)'
    description: 'folder of the in-flight dictionaries, <this>/<vehicle>/'
  # Each vehicle's room: a named room, or (with its name emptied) a room file.
  room1: {default: paper, description: "delfly1's named room (sim/rooms.py); '' with room_file1"}
  room2: {default: studio, description: "delfly2's named room; '' with room_file2"}
  room3: {default: workshop, description: "delfly3's named room; '' with room_file3"}
  room_file1: {default: '', description: "delfly1's room file (YAML, furniture too); room1:=''"}
  room_file2: {default: '', description: "delfly2's room file; room2:=''"}
  room_file3: {default: '', description: "delfly3's room file; room3:=''"}
use_sim_time: true
processes:
  # -- delfly1: the paper's room --------------------------------------------------------------
  - name: delfly1_histogram
    node_name: histogram
    namespace: delfly1
    package: delfly_ssl_learner
    executable: histogram_node
    parameters: &histogram
      - $(find-pkg-share delfly_ssl_learner)/config/histogram.yaml
      - dictionary_directory: $(var dictionary_directory)
        in_flight_seconds: $(var in_flight_seconds)
    remappings: &clock1 {/clock: /delfly1/clock}
  - name: delfly1_proximity
    node_name: proximity
    namespace: delfly1
    package: delfly_ssl_learner
    executable: proximity_node
    parameters: &proximity $(find-pkg-share delfly_ssl_learner)/config/proximity.yaml
    remappings: *clock1
  - name: delfly1_learner
    node_name: learner
    namespace: delfly1
    package: delfly_ssl_learner
    executable: learner_node
    parameters: &learner
      - $(find-pkg-share delfly_ssl_learner)/config/learner.yaml
      - model_directory: $(var model_directory)
    remappings: *clock1
    respawn: true           # a killed learner restarts from its autosave
    respawn_delay: 1.0
    respawn_max: 5
  - name: delfly1_avoidance
    node_name: avoidance
    namespace: delfly1
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: &avoidance $(find-pkg-share delfly_ssl_learner)/config/avoidance.yaml
    remappings: *clock1
  - name: delfly1_sim       # the simulators start after their vehicle's nodes
    node_name: sim
    namespace: delfly1
    package: delfly_sim_bridge
    executable: sim_node
    parameters:
      {use_sim_time: false, real_time_factor: $(var rate), room: $(var room1),
       room_file: $(var room_file1), seed: 1}
    remappings: *clock1
  # -- delfly2: the studio, 6 x 6 m -----------------------------------------------------------
  - name: delfly2_histogram
    node_name: histogram
    namespace: delfly2
    package: delfly_ssl_learner
    executable: histogram_node
    parameters: *histogram
    remappings: &clock2 {/clock: /delfly2/clock}
  - name: delfly2_proximity
    node_name: proximity
    namespace: delfly2
    package: delfly_ssl_learner
    executable: proximity_node
    parameters: *proximity
    remappings: *clock2
  - name: delfly2_learner
    node_name: learner
    namespace: delfly2
    package: delfly_ssl_learner
    executable: learner_node
    parameters: *learner
    remappings: *clock2
    respawn: true
    respawn_delay: 1.0
    respawn_max: 5
  - name: delfly2_avoidance
    node_name: avoidance
    namespace: delfly2
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: *avoidance
    remappings: *clock2
  - name: delfly2_sim
    node_name: sim
    namespace: delfly2
    package: delfly_sim_bridge
    executable: sim_node
    parameters:
      {use_sim_time: false, real_time_factor: $(var rate), room: $(var room2),
       room_file: $(var room_file2), seed: 2}
    remappings: *clock2
  # -- delfly3: the workshop, 3 x 3.5 m -------------------------------------------------------
  - name: delfly3_histogram
    node_name: histogram
    namespace: delfly3
    package: delfly_ssl_learner
    executable: histogram_node
    parameters: *histogram
    remappings: &clock3 {/clock: /delfly3/clock}
  - name: delfly3_proximity
    node_name: proximity
    namespace: delfly3
    package: delfly_ssl_learner
    executable: proximity_node
    parameters: *proximity
    remappings: *clock3
  - name: delfly3_learner
    node_name: learner
    namespace: delfly3
    package: delfly_ssl_learner
    executable: learner_node
    parameters: *learner
    remappings: *clock3
    respawn: true
    respawn_delay: 1.0
    respawn_max: 5
  - name: delfly3_avoidance
    node_name: avoidance
    namespace: delfly3
    package: delfly_ssl_learner
    executable: avoidance_node
    parameters: *avoidance
    remappings: *clock3
  - name: delfly3_sim
    node_name: sim
    namespace: delfly3
    package: delfly_sim_bridge
    executable: sim_node
    parameters:
      {use_sim_time: false, real_time_factor: $(var rate), room: $(var room3),
       room_file: $(var room_file3), seed: 3}
    remappings: *clock3
