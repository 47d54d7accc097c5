# cvt_sim parameters: the paper's defaults (Van de Ven & Demetriou, ASME
# JDSMC 133 (2011) 031008, Table 1: a 1500 kg car with 0.75 m tyres).
# A ROS 2 parameter file: the `/**` section holds the model and applies to
# every node; node sections hold what only that node uses. The model core
# (cvt_sim.model.load_config) reads the `/**` section. SI units throughout.
/**:
  ros__parameters:
    flywheel_inertia: 0.328        # I1 [kg*m^2]
    output_inertia: 210.9          # I3, drive train and vehicle [kg*m^2]
    spring_rate: 995.0             # k [N*m/rad] (12 500 N*m at two turns)
    damping_rate: 55.0             # b [N*m*s/rad] (damping ratio 0.06)
    max_spring_torque: 12500.0     # spring capacity [N*m]
    pwm_period: 0.05               # switching period [s] (20 Hz)
    load_torque: 600.0             # Tout on the output shaft [N*m]
    input_torque: 0.0              # Tin on the flywheel [N*m]
    initial_flywheel_speed: 2100.0 # omega1(0) [rad/s]
    initial_output_speed: 0.0      # omega3(0) [rad/s]
    initial_flywheel_angle: 0.0    # theta1(0) [rad]
    initial_output_angle: 0.0      # theta3(0) [rad]
    initial_spring_input_angle: 0.0  # theta2(0) [rad]
    # Road load on the output (off: the paper holds Tout constant). The car is
    # the paper's: I3 = m r^2 = 1500 * 0.375^2; config/road_load.yaml turns it on.
    vehicle_mass: 1500.0           # [kg]
    wheel_radius: 0.375            # [m] (0.75 m tyres)
    rolling_resistance: 0.0        # Crr [-]
    drag_area: 0.0                 # Cd * A [m^2]
    air_density: 1.2               # [kg/m^3]
    road_grade_percent: 0.0        # [%], > 0 uphill
    flywheel_rated_speed: 2100.0   # full state of charge [rad/s] (the paper's omega1(0))
