"""ROS-free MAVLink 2 core: framing, signing, transports, link supervision and message mapping.

Nothing in this package imports rclpy, so every state machine is unit-tested directly.
"""
