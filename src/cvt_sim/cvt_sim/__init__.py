"""cvt_sim: a switch-mode CVT emulator. The model lives in :mod:`cvt_sim.model` (no ROS)."""
