# The elbow robot twin: biceps and triceps pull the tendons of a MuJoCo elbow
# (tendon_actuator_sim/models/elbow.xml; doc/robot.md). Same actuator names as
# two_actuators.yaml, so one file serves the sim and the driver:
#   sim:    ros2 run tendon_actuator sim    --ros-args --params-file elbow.yaml
#   driver: ros2 run tendon_actuator driver --ros-args --params-file elbow.yaml \
#             -p can.emulate:=true          (emulated boards; the driver ignores sim.*)
/**:
  ros__parameters:
    actuators: [biceps, triceps]
    control_rate: 1000.0
    sim.model: elbow                 # a shipped model's name or a path to an MJCF file
    sim.joint_states_topic: joint_states
    sim.joint_state_rate: 100.0
    # ks_slope: the observer's radius correction (README, Parameters). 0.005968 /rad is
    # a / (2 rs) for the sim plant's radius growth a = 0.3 mm per turn on rs = 4 mm
    # (doc/science.md), so the twin's tendon_length is its path's change; a real spool
    # gets its own from a calibration (calibrate_ks).
    biceps:
      node_id: 1
      state_rate: 200.0
      max_tension: 300.0
      ks_slope: 0.005968             # the spool's radius growth, as the sim's plant has it
      sim.tendon: biceps             # the model's tendon this actuator pulls
    triceps:
      node_id: 2
      state_rate: 200.0
      max_tension: 300.0
      ks_slope: 0.005968
      sim.tendon: triceps
