"""Driver for proprioceptive tendon-driven actuators: one ROS node over a swappable backend."""
