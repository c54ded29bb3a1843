# A 32-actuator robot (two arms, two hands) on four 1 Mbit/s CAN buses, the left side's
# classic, the right side's CAN FD (5 Mbit/s data); one node, one file for the hardware,
# the emulated buses and the sim:
#   ros2 run tendon_actuator driver --ros-args --params-file robot_32.yaml
#   ros2 run tendon_actuator driver --ros-args --params-file robot_32.yaml -p can.emulate:=true
#   ros2 run tendon_actuator sim --ros-args --params-file robot_32.yaml
# Board mode (the board closes the tension loop), state at 500 Hz: eight boards per bus,
# worst-case load 64 % on a classic bus, 28.5 % on an FD one with one FD STATUS per board
# (the bus budget of doc/can_protocol.md; each bus's load is in /diagnostics). An FD bus
# on socketcan: ip link set can2 type can bitrate 1000000 dbitrate 5000000 fd on.
# The sim ignores the bus keys (can.*, <actuator>.bus).
/**:
  ros__parameters:
    actuators:
      - l_shoulder_flexor
      - l_shoulder_extensor
      - l_shoulder_abductor
      - l_shoulder_adductor
      - l_elbow_flexor
      - l_elbow_extensor
      - l_wrist_flexor
      - l_wrist_extensor
      - l_thumb_flexor
      - l_thumb_extensor
      - l_index_flexor
      - l_index_extensor
      - l_middle_flexor
      - l_middle_extensor
      - l_ring_flexor
      - l_ring_extensor
      - r_shoulder_flexor
      - r_shoulder_extensor
      - r_shoulder_abductor
      - r_shoulder_adductor
      - r_elbow_flexor
      - r_elbow_extensor
      - r_wrist_flexor
      - r_wrist_extensor
      - r_thumb_flexor
      - r_thumb_extensor
      - r_index_flexor
      - r_index_extensor
      - r_middle_flexor
      - r_middle_extensor
      - r_ring_flexor
      - r_ring_extensor
    control_rate: 1000.0
    diagnostics_rate: 2.0
    can:
      buses: [left_arm, left_hand, right_arm, right_hand]
      left_arm: {interface: socketcan, channel: can0, bitrate: 1000000}
      left_hand: {interface: socketcan, channel: can1, bitrate: 1000000}
      right_arm:
        {interface: socketcan, channel: can2, bitrate: 1000000, fd: true, data_bitrate: 5000000,
         fd_status: board}
      right_hand:
        {interface: socketcan, channel: can3, bitrate: 1000000, fd: true, data_bitrate: 5000000,
         fd_status: board}
    l_shoulder_flexor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_shoulder_extensor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_shoulder_abductor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_shoulder_adductor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_elbow_flexor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_elbow_extensor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_wrist_flexor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_wrist_extensor: {bus: left_arm, state_rate: 500.0, control_location: board}
    l_thumb_flexor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_thumb_extensor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_index_flexor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_index_extensor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_middle_flexor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_middle_extensor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_ring_flexor: {bus: left_hand, state_rate: 500.0, control_location: board}
    l_ring_extensor: {bus: left_hand, state_rate: 500.0, control_location: board}
    r_shoulder_flexor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_shoulder_extensor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_shoulder_abductor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_shoulder_adductor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_elbow_flexor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_elbow_extensor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_wrist_flexor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_wrist_extensor: {bus: right_arm, state_rate: 500.0, control_location: board}
    r_thumb_flexor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_thumb_extensor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_index_flexor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_index_extensor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_middle_flexor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_middle_extensor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_ring_flexor: {bus: right_hand, state_rate: 500.0, control_location: board}
    r_ring_extensor: {bus: right_hand, state_rate: 500.0, control_location: board}
