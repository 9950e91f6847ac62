# Parameters of the proximity node (delfly_ssl_learner proximity_node): sensor_msgs/Range on
# `proximity` -> delfly_ssl_msgs/NearCollision on `near_collision`.
# Use: proximity_node --ros-args --params-file proximity.yaml
/**/proximity:
  ros__parameters:
    trigger_distance: 0.5         # m, fires at or below this (the paper's IR sensor)
    debounce: 1                   # valid readings at or below the trigger to fire; 1: the
                                  # first (a vehicle that turns at once gives no second)
    hysteresis: 0.1               # m, re-arm only beyond trigger_distance + hysteresis ...
    rearm_samples: 3              # ... for this many consecutive readings
    repeat_interval: 1.0          # s, fire again while the obstacle stays within the
                                  # trigger (a turn that did not get clear); 0: never
    speed_source: parameter       # parameter | odom (latest odom twist speed)
    speed: 0.55                   # m/s, NearCollision.speed (and the fallback without odom)
    odom_timeout: 1.0             # s, older odom falls back to speed
    lockstep: false               # the simulator's lockstep (docs/lockstep.md; tools/fly)
    diagnostics_period: 1.0       # s
