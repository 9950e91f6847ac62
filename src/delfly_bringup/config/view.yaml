# Parameters of the live view (delfly_bringup view_node): Foxglove WebSocket and the
# ground-station page. test/test_config_files.py keeps this file equal to the node's table.
# Use: view_node --ros-args --params-file view.yaml
/**/view:
  ros__parameters:
    host: 127.0.0.1               # address the servers bind to (0.0.0.0: all)
    port: 8765                    # Foxglove WebSocket port (0: any free port)
    http_port: 8080               # ground-station page port (0: any free, -1: off)
    web_root: ''                  # folder of the built page; '': share/delfly_bringup/web
    # Who may connect (docs/trust.md): the Host header must be an IP address or one of
    # localhost, `host` and allowed_hosts; a browser's Origin must be on one of those hosts,
    # the host reached, or listed in allowed_origins exactly. token: every client gives it
    # as ws://...:8765/?token=... (or Authorization: Bearer); set one when host is not
    # 127.0.0.1.
    allowed_hosts: ['']           # e.g. [robot.local]
    allowed_origins: ['']         # e.g. [https://app.foxglove.dev]
    token: ''
    client_queue_bytes: 1000000   # message data queued per client; beyond: oldest dropped
    slow_client_timeout: 5.0      # s without the client's socket taking a byte: sent away
    max_clients: 64               # WebSocket clients served at once
    parameters: true              # the graph's parameters for Foxglove (get, set, updates)
    services: ['*']               # the graph's services served (patterns; ['']: none)
    client_publish: false         # let clients publish (a teleop panel), on client_topics
    client_topics: [cmd_vel]      # the only topics clients may publish on
    call_timeout: 5.0             # s, wait for a node answering through the view
    front_split: 0.5              # where `left` ends and `front` begins (histogram.yaml)
    full_scale: 3.0               # m, an estimate drawn as a full bar on the image
    scene_period: 0.5             # s, scene and marker update period
    scene_frame: odom             # frame of the scene and markers (the odometry frame)
    max_trajectory: 5000          # trajectory points kept
    markers: false                # publish view/markers (MarkerArray) for RViz
    sim_node: sim                 # simulator whose diagnostics (or parameters) give the room; '': none
    diagnostics_period: 1.0       # s
