"""The node runtime: the ROS node and what runs under it, over any backend.

The lifecycle node, its parameters, commands, services and diagnostics (rclpy), and the
control loop with the backend seam it drives (`backend.Backend`), the length store and
the state encoding. May import `core`; never `canbus`, `lab` or the sim: backends build
on it, not it on them. The control loop, the backend seam, the parameter table and the
length store import no rclpy, so the CAN side can use them.
"""
