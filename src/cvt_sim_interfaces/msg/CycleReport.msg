# Exact figures of one closed PWM period, published when the period ends.

std_msgs/Header header          # stamp: the period's end [simulated time]
uint64 period_index             # which period (0 = first)
float64 period_start            # [s, simulated time since start/reset]
float64 period                  # its length [s]
uint8 actuator                  # what was applied (PwmCommand.ACTUATOR_*)
float64 on_time                 # [s]
float64 torque_reference        # the command's reference [N*m]
float64 integral_torque         # exact integral of y dt over the period [N*m*s]
float64 integral_torque_sq      # exact integral of y^2 dt [N^2*m^2*s]
float64 mean_torque             # integral_torque / period [N*m]
float64 peak_torque             # max y over the period [N*m]
float64 min_torque              # min y over the period [N*m]
float64 tracking_error          # sqrt(integral of (y - torque_reference)^2 dt) [N*m*s^0.5]
float64 rms_error               # tracking_error / sqrt(period) [N*m]
float64 input_work              # integral of Tin * omega1 [J]
float64 load_work               # integral of Tout * omega3: energy delivered to the load [J]
float64 dissipated              # damper loss [J]
float64 spring_energy_change    # [J]
float64 flywheel_energy_change  # [J]
uint32 mode_changes             # mode changes within the period
