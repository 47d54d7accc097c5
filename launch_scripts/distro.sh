# Sourced by setup and env.sh: which ROS 2 wheels, venv and workspace
# install a run uses. CVT_SIM_DISTRO=kilted (the default) or jazzy (the LTS);
# a sourced ROS 2 (ROS_DISTRO set) is used as it is, in the Kilted places.
_cvt_distro="${CVT_SIM_DISTRO:-kilted}"
case "$_cvt_distro" in
    kilted) _cvt_suffix="" ;;
    jazzy)  _cvt_suffix="-jazzy" ;;
    *) echo "cvt_sim: CVT_SIM_DISTRO='$_cvt_distro' is not one of: kilted, jazzy" >&2
       return 2 2>/dev/null || exit 2 ;;
esac
_cvt_venv="${CVT_SIM_VENV:-$_cvt_root/.venv$_cvt_suffix}"
_cvt_install="$_cvt_root/ros2_ws/install$_cvt_suffix"
_cvt_build="$_cvt_root/ros2_ws/build$_cvt_suffix"
_cvt_ros_reqs="$_cvt_root/launch_scripts/requirements-ros$_cvt_suffix.txt"
_cvt_constraints="$_cvt_root/launch_scripts/constraints$_cvt_suffix.txt"
