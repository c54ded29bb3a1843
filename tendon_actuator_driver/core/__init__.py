"""Pure physics and algorithms shared by the driver and the sim.

Nothing in this package imports rclpy or python-can: it is plain Python and numpy, so it
is tested on its own and used by every backend alike.
"""
