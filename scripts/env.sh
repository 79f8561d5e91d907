# shellcheck shell=bash
# Source this (after scripts/setup_env.sh) to use the project's venv:
#     source scripts/env.sh
# It is also sourced by scripts/run_tests.sh and scripts/run_demo.sh.
#
# What rclpy from the ROS 2 wheels needs:
# - LD_LIBRARY_PATH: nothing to do. The wheels ship `ros_wheels_bootstrapper.pth`, which
#   re-executes every venv python once with LD_LIBRARY_PATH pointing at the wheels'
#   ros_*.libs folders (guard variable _ROS_WHEELS_BOOTSTRAP_COMPLETE=1). Do not set that
#   guard by hand: a child python that inherits it without the matching LD_LIBRARY_PATH
#   cannot load rclpy.
# - AMENT_PREFIX_PATH: not needed to create nodes. A sourced full ROS install (its
#   PYTHONPATH/AMENT_PREFIX_PATH) would shadow the venv's rclpy, so we drop it here.
# - A writable log directory: rcl's logger needs $HOME or ROS_LOG_DIR, else rclpy.init()
#   fails with "Failed to get logging directory".
# - RMW_IMPLEMENTATION: the only rmw installed is Fast DDS; we name it to be explicit.

CANFIELD_REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CANFIELD_VENV="$CANFIELD_REPO/.venv"
export CANFIELD_REPO CANFIELD_VENV

if [[ -n "${AMENT_PREFIX_PATH:-}" || "${PYTHONPATH:-}" == */opt/ros/* ]]; then
    echo "env.sh: ignoring the sourced ROS install (AMENT_PREFIX_PATH/PYTHONPATH); using $CANFIELD_VENV" >&2
    unset AMENT_PREFIX_PATH PYTHONPATH COLCON_PREFIX_PATH
fi
case ":$PATH:" in
    *":$CANFIELD_VENV/bin:"*) ;;
    *) export PATH="$CANFIELD_VENV/bin:$PATH" ;;
esac
export VIRTUAL_ENV="$CANFIELD_VENV"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$CANFIELD_REPO/log/ros}"
mkdir -p "$ROS_LOG_DIR"
export PYTHONUNBUFFERED=1

# canfield_enter_netns SCRIPT ARGS...: re-run SCRIPT (bash) inside a fresh private network
# namespace in which only loopback exists, so no ROS/DDS or CAN-over-UDP traffic can leave
# the machine. The re-run sees CANFIELD_NETNS_STAGE=inner and must call
# canfield_setup_netns first. Returns the inner exit status.
canfield_enter_netns() {
    local script="$1"; shift
    local -a cmd
    if [[ "$(id -u)" == 0 ]] && unshare -n true 2>/dev/null; then
        cmd=(unshare -n)
    else
        cmd=(unshare -rn)
    fi
    CANFIELD_OUTER_NETNS="$(readlink /proc/self/ns/net)" CANFIELD_NETNS_STAGE=inner \
        "${cmd[@]}" bash "$script" "$@"
}

# canfield_setup_netns: inside the namespace, bring lo up with a multicast route, check
# that the namespace is really private, and export CANFIELD_NETNS=1 and the ROS
# discovery settings. Exits the shell on failure.
canfield_setup_netns() {
    local here links
    here="$(readlink /proc/self/ns/net)"
    if [[ -z "${CANFIELD_OUTER_NETNS:-}" || "$here" == "$CANFIELD_OUTER_NETNS" ]]; then
        echo "netns: refusing: not in a fresh network namespace (here=$here outer=${CANFIELD_OUTER_NETNS:-?})" >&2
        exit 97
    fi
    # Check before touching anything: never change a shared namespace's lo or routes.
    links="$(ip -o link show | awk -F': ' '{print $2}' | sed 's/@.*//' | sort | tr '\n' ' ')"
    if [[ "$links" != "lo " ]]; then
        echo "netns: refusing: interfaces other than lo present: $links" >&2
        exit 97
    fi
    if [[ -n "$(ip route show default)" ]]; then
        echo "netns: refusing: a default route exists" >&2
        exit 97
    fi
    ip link set lo up
    ip route add 224.0.0.0/4 dev lo
    export CANFIELD_NETNS=1
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$((RANDOM % 102))}"
}
