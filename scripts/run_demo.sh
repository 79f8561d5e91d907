#!/usr/bin/env bash
# The main job: sets itself up, then runs the whole system in simulation
# (`canfield-demo`, arguments passed through) inside a private network namespace, so the
# demo's ROS nodes and simulated CAN bus never reach the network.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SELF="$REPO/scripts/run_demo.sh"

if [[ "${CANFIELD_NETNS_STAGE:-}" == inner ]]; then
    unset CANFIELD_NETNS_STAGE
    # shellcheck source=scripts/env.sh
    source "$REPO/scripts/env.sh"
    canfield_setup_netns
    cd "$REPO"
    exec "$CANFIELD_VENV/bin/canfield-demo" "$@"
fi

bash "$REPO/scripts/setup_env.sh"
# shellcheck source=scripts/env.sh
source "$REPO/scripts/env.sh"
canfield_enter_netns "$SELF" "$@"
