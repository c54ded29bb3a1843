"""The lab: tools a user runs around the node, not parts of it.

The recorder and its rosbag2/MCAP format (`bag`), the experiment runner, the bag
analysis and its report (tables and plots), and the auto-tuner. They talk to a running
node over ROS like any client; may import `core` and `runtime`'s helpers (signals);
never `canbus` or the sim. `bag` and `report` import no rclpy, so they are tested alone.
"""
