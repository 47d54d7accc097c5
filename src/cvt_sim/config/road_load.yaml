# The paper's car on the road: rolling resistance and drag on the output shaft,
# the load updated at each PWM period boundary from the output speed. Use after
# cvt_sim.yaml: ros2 run cvt_sim plant --ros-args --params-file cvt_sim.yaml
#   --params-file road_load.yaml (the controller takes the same files).
/**:
  ros__parameters:
    load_torque: 0.0               # no extra load beyond the road's [N*m]
    rolling_resistance: 0.010      # Crr, passenger-car tyres on asphalt [-]
    drag_area: 0.66                # Cd 0.30 * 2.2 m^2 [m^2]
    air_density: 1.2               # [kg/m^3]
    road_grade_percent: 0.0        # [%]
