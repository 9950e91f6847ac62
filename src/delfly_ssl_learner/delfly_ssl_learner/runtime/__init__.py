"""The node runtime every delfly-ssl node uses (the learner package's, the simulator's, the
hardware bridge's), so the nodes' skeletons cannot drift apart:

- `entry`: `run_node()`, the process entry point (signals, clean exit, configuration errors);
- `exit_status`: EXIT_CONFIG (78) and EXIT_USAGE (2), rclpy-free for the launcher;
- `executor`: the fault-isolating executor (a callback's exception is counted, not fatal);
- `params`: parameter tables (`ParamSpec`, `ParameterTable`, validators, `config_specs()` from
  a core config dataclass);
- `rejections`: `RejectionCounter` and the stamp checks;
- `diagnostics`: the one diagnostics publisher (`DiagnosticsReporter`);
- `qos`: the named QoS profiles of DESIGN section 4.

Import from the submodules (this package's `__init__` imports nothing).
"""
