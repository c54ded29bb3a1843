# State of one tendon actuator, as sampled by the control loop.
# Every float is in SI units. Until the first sensor reading has arrived, `measured`
# is false and every measured value below is NaN: nothing here is ever made up.

# mode is the actuator's safety state (README, Safety). Only an `enable` call enters
# TENSION, only from DISABLED; a tension command never changes the mode. OPEN_LOOP,
# PRETENSION and TARE are procedures, cancelled by any stop.
uint8 MODE_DISABLED = 0      # motor unpowered, duty 0
uint8 MODE_TENSION = 1       # closed-loop tension control on tension_setpoint
uint8 MODE_OPEN_LOOP = 2     # duty set directly (feedforward calibration sweep)
uint8 MODE_FAULT = 3         # latched fault: duty 0 until clear_fault, then DISABLED
uint8 MODE_PRETENSION = 4    # reeling in slack until the load cell sees the pretension
uint8 MODE_TARE = 5          # measuring the load-cell zero, motor unpowered

# adaptation: the online feedforward estimate (README: Parameters, adapt_ff).
uint8 ADAPTATION_OFF = 0       # adapt_ff 0: kff_estimate is the configured kff
uint8 ADAPTATION_LEARNING = 1  # taut, in tension control, not saturated: the estimate moves
uint8 ADAPTATION_FROZEN = 2    # adapt_ff 1 but held (slack, saturated, a procedure, disabled)
uint8 ADAPTATION_UNKNOWN = 3   # the device does not report it (kff_estimate, confidence NaN)

uint32 FAULT_OVER_TENSION = 1     # measured tension above max_tension + tension_fault_margin
uint32 FAULT_SENSOR_RANGE = 2     # a sensor reading outside its physical range
uint32 FAULT_COMMS_TIMEOUT = 4    # no sensor data from the device within the timeout
uint32 FAULT_DEVICE = 8           # the device reported a fault of its own
uint32 FAULT_EMERGENCY_STOP = 16  # emergency stop requested
uint32 FAULT_HOST_STALL = 32      # the host stalled (no control cycle) for host_stall_limit while driving
uint32 FAULT_HOST_OVERLOAD = 64   # host mode: too many recent control cycles late (README: Safety)

std_msgs/Header header        # stamp: time of the sensor reading; frame_id: actuator name
string name                   # actuator name, as in the configuration
bool measured                 # false until the first sensor reading
uint8 mode                    # one of MODE_*
uint32 faults                 # bit set of FAULT_*, latched until clear_fault
bool watchdog_tripped         # no tension command within command_timeout
float64 tension               # measured tendon tension (N)
float64 tension_setpoint      # setpoint in force after limits and rate limiting (N)
float64 tension_command       # last accepted command before rate limiting (N)
float64 duty                  # duty sent to the motor driver, signed fraction of full scale [-1, 1]
float64 motor_current         # measured motor current (A)
float64 spool_angle           # cumulative spool angle from the length reference (rad)
float64 spool_angle_raw       # single-turn Hall reading in [0, 2*pi) (rad)
float64 tendon_length         # observed tendon length (m)
float64 tendon_velocity       # observed tendon velocity, positive when reeling in (m/s)
bool length_referenced        # false while the length has no valid reference
float64 p_term                # proportional part of duty (fraction)
float64 i_term                # integral part of duty (fraction)
float64 d_term                # derivative part of duty (fraction)
float64 ff_term               # feedforward part of duty (fraction)
float64 damping_term          # velocity damping part of duty (fraction)
float64 kff_estimate          # feedforward gain in use (duty/N): the adapted one when adapt_ff
float64 adaptation_confidence # confidence of the estimate, 0 (none yet) .. 1
uint8 adaptation              # one of ADAPTATION_*
