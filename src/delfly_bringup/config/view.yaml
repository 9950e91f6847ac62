# Parameters of the live view (delfly_ssl_learner view_node): Foxglove WebSocket and the
# ground-station page. test/test_config_files.py keeps this file equal to the node's table.
# Use: view_node --ros-args --params-file view.yaml
/**/view:
  ros__parameters:
    host: 127.0.0.1               # address the servers bind to (0.0.0.0: all)
    port: 8765                    # Foxglove WebSocket port (0: any free port)
    http_port: 8080               # ground-station page port (0: any free, -1: off)
    web_root: ''                  # folder of the built page; '': share/delfly_ssl_learner/web
    front_split: 0.5              # where `left` ends and `front` begins (histogram.yaml)
    full_scale: 3.0               # m, an estimate drawn as a full bar on the image
    scene_period: 0.5             # s, scene and marker update period
    scene_frame: odom             # frame of the scene and markers (the odometry frame)
    max_trajectory: 5000          # trajectory points kept
    markers: false                # publish view/markers (MarkerArray) for RViz
    sim_node: sim                 # simulator node asked for the room; '': none
    diagnostics_period: 1.0       # s
