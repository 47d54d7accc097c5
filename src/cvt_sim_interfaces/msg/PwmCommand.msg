# One PWM setting for the switch-mode CVT. It takes effect at the next PWM
# period boundary and is kept there (as a hardware timer would) until the
# next command. Each period starts with the actuator on for on_time, then off.

uint8 ACTUATOR_NONE=0    # clutch and brake both released
uint8 ACTUATOR_CLUTCH=1  # generative: the clutch is the switch
uint8 ACTUATOR_BRAKE=2   # regenerative: the brake is the switch

std_msgs/Header header   # stamp: when the command was issued [simulated time]
uint8 actuator           # one of ACTUATOR_*
float64 period           # PWM period [s], in (0, 10]
float64 on_time          # actuator on-time at the start of each period [s], in [0, period]
float64 torque_reference # spring torque the command aims at [N*m] (for the tracking report)
