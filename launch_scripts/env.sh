# Source me (bash): sets up a shell for cvt_sim after launch_scripts/setup.
#   source launch_scripts/env.sh
# Puts cvt-sim, the ROS 2 executables (plant, controller, ...) and the
# Python packages on hand, and confines DDS discovery to this host unless
# the caller already chose otherwise.

_cvt_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$_cvt_root/launch_scripts/distro.sh" || return 2 2>/dev/null || exit 2

if [ ! -x "$_cvt_venv/bin/python" ] || [ ! -f "$_cvt_install/setup.bash" ]; then
    echo "cvt_sim: not set up yet for $_cvt_distro; run $_cvt_root/launch_scripts/setup" >&2
    return 1 2>/dev/null || exit 1
fi

_cvt_forget_other_installs
export CVT_SIM_PREFIXES="$_cvt_venv:$_cvt_install"

# shellcheck disable=SC1091
VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_cvt_venv/bin/activate"
if [ -z "${ROS_DISTRO:-}" ]; then
    # The wheels install into the venv but do not register it as an ament prefix.
    export AMENT_PREFIX_PATH="$_cvt_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
fi
# colcon's setup files tolerate unset variables only without `set -u`.
_cvt_had_u=0; case $- in *u*) _cvt_had_u=1; set +u;; esac
# shellcheck disable=SC1091
source "$_cvt_install/setup.bash"
[ "$_cvt_had_u" = 1 ] && set -u
_cvt_forget_other_installs  # an underlay that colcon recorded when it built this one over another
# colcon does not chain the venv (it has no local_setup), so add it back.
case ":$AMENT_PREFIX_PATH:" in *":$_cvt_venv:"*) ;; *) export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$_cvt_venv";; esac
export PATH="$_cvt_install/cvt_sim/lib/cvt_sim:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export CVT_SIM_ROOT="$_cvt_root"
export CVT_SIM_DISTRO="$_cvt_distro"
unset -f _cvt_forget_other_installs _cvt_under
unset _cvt_root _cvt_venv _cvt_had_u _cvt_distro _cvt_suffix _cvt_install _cvt_build _cvt_ros_reqs _cvt_constraints
