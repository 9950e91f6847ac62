# Parameters of the avoidance controller (delfly_ssl_learner avoidance_node).
# Use: avoidance_node --ros-args --params-file avoidance.yaml
# Types are part of the contract: write floats with a decimal point (10.0, not 10).
/**/avoidance:
  ros__parameters:
    rate: 10.0                    # Hz, cmd_vel on the node clock (sim time aware)
    command_on_estimate: false    # true: also cmd_vel at once on each estimate (image -> cmd_vel
                                  # without waiting for the timer: bench/bench_live_latency.py)
    lockstep: false               # one answer per frame in the simulator's lockstep (docs/)
    forward_speed: 0.55           # m/s, the paper's straight flight speed
    # Vision control (paper V-B / VI): turn left while front < front_threshold or
    # left < left_threshold; the left threshold is more conservative (larger).
    vision_start_time: -1.0       # s; -1 never (proximity-only), 0 from the start, 300.0 = Fig. 6
    vision_start_reference: elapsed  # elapsed: since node start | clock: the clock value
    front_threshold: 1.5          # m (the paper's flight value 1.2 turns too late with k-NN
    left_threshold: 1.8           # m  estimates: docs/results.md; paper preset: 1.2 / 1.5)
    threshold_hysteresis: 0.0     # m, 0 is the paper's plain threshold
    vision_turn_extra_deg: 15.0   # turn on this far once a vision turn ends (0: the paper)
    vision_turn_direction: left   # left (the paper) | away: right when the left estimate is
    turn_away_margin: 0.3         # m nearer than the front one (an oblique approach on the left)
    vision_turn_rate: 1.5         # rad/s, left positive (turn radius 0.37 m at 0.55 m/s)
    vision_turn_speed_factor: 1.0 # share of forward_speed during a vision turn (1: the paper)
    estimate_source: filtered     # filtered (distance_filtered) | raw (distance) | nearer
    front_region: front
    left_region: left
    # No estimates for estimate_timeout s while vision is on: proximity-only at stale_speed,
    # diagnostics WARN. With a stale_speed other than the labelling speed, run the proximity
    # node with speed_source: odom so the labels use the real speed.
    estimate_timeout: 1.0         # s
    stale_speed: 0.3              # m/s
    # An estimate is as old as its image (its stamp against the node clock): subtract the
    # distance flown since (forward_speed x age) before the thresholds, so a lagging graph
    # turns earlier; an image older than estimate_timeout makes the estimates stale too.
    lag_compensation: true
    proximity_reflex: true        # vision on: a near collision still turns (false: counted)
    # Evasive turn at each near collision (both modes): a uniform random angle in
    # [evasive_angle_min, evasive_angle_max] at evasive_turn_rate, then straight flight.
    evasive_direction: seen_side  # random (seeded) | alternate | left | right | open_side |
                                  # seen_side (vision on: left unless the left is near)
    evasive_angle_min: 90.0       # degrees
    evasive_angle_max: 180.0      # degrees
    evasive_turn_rate: 1.5        # rad/s
    evasive_speed: 0.05           # m/s (turn radius 0.03 m: nearly in place; 0.2 before)
    seed: 0
    diagnostics_period: 1.0       # s
# The paper's settings (tools/fly --paper-defaults):
#   front_threshold: 1.2
#   left_threshold: 1.5
#   evasive_direction: random
#   vision_turn_extra_deg: 0.0
#   evasive_speed: 0.2            (the paper gives none; its preset's figures were flown so)
