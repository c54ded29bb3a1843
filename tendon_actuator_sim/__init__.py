"""Simulated tendon actuators behind the driver's very own node and interfaces."""
