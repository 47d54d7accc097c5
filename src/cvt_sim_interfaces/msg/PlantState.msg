# Full state of the emulated switch-mode CVT at one exact simulated instant.

uint8 MODE_ENGAGED=0    # clutch on: spring input turns with the flywheel
uint8 MODE_HELD=1       # switches off, spring wound (delta > 0): the ratchet holds the spring input
uint8 MODE_FREE=2       # switches off, delta = 0: the spring input turns with the output
uint8 MODE_BRAKED=3     # brake on: spring input held
uint8 MODE_RELEASED=4   # brake off, delta < 0: the over-running clutch drives the flywheel
uint8 MODE_STALLED=5    # clutch on with the flywheel at rest against the ratchet
uint8 MODE_RELEASED_AT_REST=6  # brake off, delta < 0, the flywheel at rest: the ratchet holds it and the spring input
uint8 MODE_HELD_AT_REST=7      # switches off, delta > 0, a drag (Tin < 0) on a flywheel at rest: held with the spring input
uint8 MODE_BRAKED_AT_REST=8    # brake on, a drag (Tin < 0) on a flywheel at rest: held with the spring input

uint8 SIM_RUNNING=0        # sim_state: lockstep runs freely (always, in real time)
uint8 SIM_PAUSED=1         # /cvt/sim_control paused it
uint8 SIM_STEPPING=2       # stepping a number of periods, then paused
uint8 SIM_RUNNING_UNTIL=3  # running until a simulated time, then paused

std_msgs/Header header          # stamp: the exact simulated time of this sample
uint8 mode                      # one of MODE_*
uint64 period_index             # PWM period this sample lies in (0 = first)
float64 period_start            # simulated time that period started [s] (periods may differ in length)
float64 time_in_period          # time since that period started [s]
float64 flywheel_angle          # theta1 [rad]
float64 spring_input_angle      # theta2 [rad]
float64 output_angle            # theta3 [rad]
float64 flywheel_speed          # omega1 [rad/s]
float64 spring_input_speed      # omega2 [rad/s]
float64 output_speed            # omega3 [rad/s]
float64 deflection              # delta = theta2 - theta3 [rad]
float64 spring_torque           # y = k * delta [N*m]
float64 damper_torque           # b * (omega2 - omega3) [N*m]
float64 load_torque             # Tout on the output [N*m]
float64 input_torque            # Tin on the flywheel [N*m]
float64 vehicle_speed           # road speed wheel_radius * omega3 [m/s]
float64 flywheel_state_of_charge  # flywheel energy / its energy at flywheel_rated_speed [-]
float64 flywheel_energy         # 1/2 I1 omega1^2 [J]
float64 output_energy           # 1/2 I3 omega3^2 [J]
float64 spring_energy           # 1/2 k delta^2 [J]
float64 input_work              # integral of Tin * omega1 since start/reset [J]
float64 load_work               # integral of Tout * omega3 since start/reset [J]
float64 dissipated              # damper loss since start/reset [J]
float64 energy_residual         # energy balance residual (rounding only) [J]
bool watchdog_active            # true while the watchdog holds both switches released
uint64 watchdog_trips           # times the watchdog fired since start/reset
uint64 overruns                 # samples published after their deadline (real-time clock)
uint64 late_commands            # commands that arrived after the period they were meant for began
uint64 refused_commands         # commands refused: bad fields or stamps (stale, future, out of order)
uint64 dropped_commands         # commands lost to fault injection (fault_drop_probability)
uint64 foreign_commands         # commands refused: another publisher holds the command claim
bool overloaded                 # the plant cannot hold its sample rate in real time (see overload_policy)
float64 publish_rate            # samples published per simulated second now [Hz] (publish_rate_hz, or less after a degrade)
uint8 sim_state                 # SIM_*: lockstep's simulated-time control (/cvt/sim_control)
uint8 lifecycle_state           # the plant's lifecycle state, as lifecycle_msgs/State ids: 2 inactive, 3 active
