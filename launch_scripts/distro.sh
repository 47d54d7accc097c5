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

# A shell that set up another cvt_sim install (another checkout, or this one's other
# distribution) keeps its paths, and mixing two is what breaks: one's typesupport
# libraries load into the other's rclpy ("undefined symbol"), and a workspace built
# over another records it as an underlay for good. So env.sh and setup first take out
# of the path variables every entry of the install env.sh last set up
# (CVT_SIM_PREFIXES), and of this checkout's other venvs and installs.
_cvt_under() {  # _cvt_under PATH DIR...: PATH is one of the DIRs (glob patterns) or inside one
    local p="$1" d; shift
    for d in "$@"; do
        # shellcheck disable=SC2053  # the directories are patterns on purpose
        [[ "$p" == $d || "$p" == $d/* ]] && return 0
    done
    return 1
}
_cvt_forget_other_installs() {
    local mine="$_cvt_venv:$_cvt_install" old_venv="" old_install="" var p kept parts
    if [ -n "${CVT_SIM_PREFIXES:-}" ] && [ "$CVT_SIM_PREFIXES" != "$mine" ]; then
        old_venv="${CVT_SIM_PREFIXES%%:*}"; old_install="${CVT_SIM_PREFIXES#*:}"
        echo "cvt_sim: this shell had $old_install set up; using $_cvt_install instead" >&2
        unset VIRTUAL_ENV
        unset -f deactivate 2>/dev/null || true  # the old venv's: it would restore the old PATH
    fi
    for var in PATH PYTHONPATH LD_LIBRARY_PATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH COLCON_PREFIX_PATH \
               PKG_CONFIG_PATH; do
        kept=""
        IFS=: read -ra parts <<< "${!var:-}"
        for p in "${parts[@]}"; do
            if ! _cvt_under "$p" "$_cvt_venv" "$_cvt_install"; then  # ours stay
                if { [ -n "$old_venv" ] && _cvt_under "$p" "$old_venv" "$old_install"; } ||
                   _cvt_under "$p" "$_cvt_root/.venv" "$_cvt_root/.venv-*" "$_cvt_root/ros2_ws/install*"; then
                    continue
                fi
            fi
            kept="${kept:+$kept:}$p"
        done
        if [ -n "$kept" ]; then export "$var=$kept"; else unset "$var"; fi
    done
}
