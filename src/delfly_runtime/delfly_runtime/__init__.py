"""delfly_runtime: the node runtime every delfly-ssl node uses (the learner package's, the
simulator's, the hardware bridge's, the live view's), so the nodes' skeletons cannot drift
apart. Below the learner in the dependency order; it imports no other delfly-ssl package.

- `entry`: `run_node()`, the process entry point (signals, clean exit, configuration errors);
- `exit_status`: EXIT_CONFIG (78), EXIT_STARTUP (70) and EXIT_USAGE (2), rclpy-free for the
  launcher;
- `errors`: the runtime's base error and `ConfigError`, rclpy-free, which every package's
  configuration errors derive from (so `run_node` ends them with EXIT_CONFIG);
- `fields`: `described()` config dataclass fields, rclpy-free, for the cores;
- `executor`: the fault-isolating executor (a callback's exception is counted, not fatal),
  and `StartUp`, a node's start-up work, whose exception ends the process for a respawn;
- `native_stderr`: rclpy-free, the throttle of lines C code writes to stderr itself (one per
  malformed message from the type support);
- `params`: parameter tables (`ParamSpec`, `ParameterTable`, validators, `config_specs()` from
  a core config dataclass);
- `rejections`: `RejectionCounter` and the stamp checks;
- `diagnostics`: the one diagnostics publisher (`DiagnosticsReporter`);
- `latched`: `RepeatedAnnouncement`, a latched announcement also repeated (a late joiner's
  DDS can miss the latched copy);
- `qos`: the named QoS profiles of the design's topics (DESIGN.md section 4, kept beside
  the repository, not in it; the README's "The ROS interface").

Import from the submodules (this package's `__init__` imports nothing).
"""
