# The torque reference ahead: what a predictive controller aims at. Evenly
# spaced points from the stamp on (trajectory_msgs/JointTrajectory would fit
# but is not in every install; this is its one-joint, uniform-time subset).

std_msgs/Header header   # stamp: the time of the first point [simulated time]
float64 interval         # time between points [s], > 0
float64[] torque         # reference spring torque [N*m] at stamp + i * interval
