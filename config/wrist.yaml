# The wrist robot twin: four tendons at the corners of the forearm, each crossing both
# wrist joints (tendon_actuator_sim/models/wrist.xml; doc/robot.md).
#   sim:    ros2 run tendon_actuator sim    --ros-args --params-file wrist.yaml
#   driver: ros2 run tendon_actuator driver --ros-args --params-file wrist.yaml \
#             -p can.emulate:=true          (emulated boards; the driver ignores sim.*)
/**:
  ros__parameters:
    actuators: [fcr, fcu, ecr, ecu]    # flexor/extensor carpi radialis/ulnaris
    control_rate: 1000.0
    sim.model: wrist
    sim.joint_state_rate: 100.0
    # ks_slope 0.005968 /rad: the sim plant's radius growth (0.3 mm per turn on 4 mm,
    # a / (2 rs)), so that tendon_length follows the path; see config/elbow.yaml.
    fcr: {node_id: 1, state_rate: 200.0, max_tension: 150.0, ks_slope: 0.005968, sim.tendon: fcr}
    fcu: {node_id: 2, state_rate: 200.0, max_tension: 150.0, ks_slope: 0.005968, sim.tendon: fcu}
    ecr: {node_id: 3, state_rate: 200.0, max_tension: 150.0, ks_slope: 0.005968, sim.tendon: ecr}
    ecu: {node_id: 4, state_rate: 200.0, max_tension: 150.0, ks_slope: 0.005968, sim.tendon: ecu}
