# An example room file: a 6 x 5 m lab with a table, a cupboard along the north wall and a
# pillar (the format: delfly_sim_bridge/sim/room_file.py). Fly it with
#   tools/fly --room $(ros2 pkg prefix delfly_sim_bridge)/share/delfly_sim_bridge/config/rooms/furnished_lab.yaml
#   sim_node --ros-args -p room_file:=<this file>
#   delfly rooms --room <this file>
# Copy it beside photographs of your own lab and name them as textures: a path is relative to
# the room file (west: photos/west_wall.jpg).
#
# Coordinates: x east along the south wall, y north, the origin in the south-west corner; an
# obstacle's x, y are its centre. Boxes stand on the floor, pillars reach the ceiling. The
# table is lower than the camera (1 m): it is seen, and flown over, as a real one would be.
name: furnished_lab
description: 6 x 5 m lab, a table, a cupboard along the north wall and a pillar
role: reporting
size: {width: 6.0, depth: 5.0, height: 2.5}
textures:
  west: procedural:tiles:41
  east: skimage:coffee
  south: procedural:bricks:43
  north: procedural:stripes:44
  floor: procedural:noise:45#a09080
  ceiling: procedural:plain:46#f0f0f0
texture_scale_m: {wall: 1.4}
start: {x: 1.0, y: 1.0, yaw: 0.0}
obstacles:
  - {type: box, name: table, x: 2.0, y: 3.0, size: [1.6, 0.9], height: 0.75,
     texture: procedural:marble:47, texture_scale_m: 0.8}
  - {type: box, name: cupboard, x: 4.2, y: 4.75, size: [1.8, 0.5], height: 2.0,
     texture: procedural:stripes:48#d0b090}
  - {type: pillar, name: pillar, x: 4.3, y: 2.0, radius: 0.25, texture: procedural:dots:49}
