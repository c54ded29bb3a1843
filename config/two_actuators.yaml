# Two actuators on one node: the sim and the driver read the same file.
#   sim:    ros2 run tendon_actuator sim    --ros-args --params-file two_actuators.yaml
#   driver: ros2 run tendon_actuator driver --ros-args --params-file two_actuators.yaml
# Every per-actuator parameter not named here keeps its default (see README).
/**:
  ros__parameters:
    actuators: [biceps, triceps]
    control_rate: 1000.0
    biceps:
      state_rate: 100.0
      max_tension: 300.0
    triceps:
      state_rate: 100.0
      max_tension: 300.0
