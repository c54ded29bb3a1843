# A tendon-driven arm of eight actuators on one node (sim or driver, same file).
/**:
  ros__parameters:
    actuators: [shoulder_flexor, shoulder_extensor, shoulder_abductor, shoulder_adductor,
                elbow_flexor, elbow_extensor, wrist_flexor, wrist_extensor]
    control_rate: 1000.0
    diagnostics_rate: 2.0
    shoulder_flexor: {max_tension: 320.0, state_rate: 200.0}
    shoulder_extensor: {max_tension: 320.0, state_rate: 200.0}
    shoulder_abductor: {max_tension: 300.0}
    shoulder_adductor: {max_tension: 300.0}
    elbow_flexor: {max_tension: 250.0, command_timeout: 0.5, timeout_action: hold}
    elbow_extensor: {max_tension: 250.0, command_timeout: 0.5, timeout_action: hold}
    wrist_flexor: {max_tension: 150.0, max_duty: 0.6}
    wrist_extensor: {max_tension: 150.0, max_duty: 0.6}
