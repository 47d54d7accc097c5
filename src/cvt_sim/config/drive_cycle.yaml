# The drive-cycle machine: the paper's car on the road (as road_load.yaml)
# with a lightly damped spring. The paper's damper (damping ratio 0.06,
# b = 55 N*m*s/rad) sits across the spring, so every clutch pulse slips it at
# the flywheel's speed: it dissipates about b * omega1 * omega3, 0.6-0.9 MW at
# 10 km/h, and empties the flywheel ~7 s into the urban cycle. A steel spring's
# own damping (ratio 0.001) lets the cycle run on the flywheel's charge.
/**:
  ros__parameters:
    damping_rate: 0.9162           # b [N*m*s/rad], damping ratio 0.001
    load_torque: 0.0               # [N*m]
    rolling_resistance: 0.010      # Crr [-]
    drag_area: 0.66                # Cd * A [m^2]
    air_density: 1.2               # [kg/m^3]
    road_grade_percent: 0.0        # [%]
