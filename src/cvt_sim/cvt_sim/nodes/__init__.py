"""ROS 2 nodes: thin shells that translate topics and parameters to cvt_sim.model calls."""
