"""delfly_hw_bridge: MAVLink bridge to the DelFly autopilot and camera board, and its emulator."""
