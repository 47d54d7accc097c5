# The paper's start (Table 1 machine at rest, flywheel at 2100 rad/s,
# Tout = 600 N*m), then a few periods of generative, idle and regenerative
# switching. Run: cvt-sim simulate src/cvt_sim/scenarios/paper_first_periods.yaml --out out/run.csv
load_torque: 600.0
input_torque: 0.0
sample_interval: 0.0005
periods:
  - {actuator: clutch, duty: 0.006}           # the paper's best first pulse
  - {actuator: clutch, duty: 0.0001, repeat: 9}
  - {actuator: none, repeat: 4}
  - {actuator: brake, duty: 0.02, repeat: 4, torque_reference: -300.0}
