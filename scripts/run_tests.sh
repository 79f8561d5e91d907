#!/usr/bin/env bash
# The test command: sets itself up, then runs
#   1. pytest inside a private network namespace (only loopback exists, so no ROS/DDS or
#      CAN-over-UDP traffic can leave the machine);
#   2. the hardware-in-the-loop tier, scripts/hil_tier.sh, outside it (it boots
#      User-Mode Linux), when that script exists and is executable.
# Extra arguments go to pytest:  scripts/run_tests.sh -k kin   scripts/run_tests.sh test/test_x.py -x
# The HIL tier runs on a plain run; with pytest arguments it is skipped unless
# CANFIELD_RUN_HIL=1. CANFIELD_RUN_HIL=0 always skips it.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SELF="$REPO/scripts/run_tests.sh"

if [[ "${CANFIELD_NETNS_STAGE:-}" == inner ]]; then
    # ---- stage 2: inside the private network namespace -----------------------------
    unset CANFIELD_NETNS_STAGE
    # shellcheck source=scripts/env.sh
    source "$REPO/scripts/env.sh"
    canfield_setup_netns
    ROS_LOG_DIR="$(mktemp -d "${TMPDIR:-/tmp}/canfield-ros-log.XXXXXX")"
    export ROS_LOG_DIR
    cd "$REPO"
    # Default to test/ unless the caller names test paths (a file, dir or node id).
    have_path=0 prev=""
    for arg in "$@"; do
        case "$prev" in
            -k|-m|-p|-o|-c|-W|--rootdir|--deselect|--ignore|--ignore-glob|--confcutdir|--basetemp|--timeout|--maxfail|--junitxml|--junit-xml|-n) prev=""; continue ;;
        esac
        prev="$arg"
        [[ "$arg" == -* ]] && continue
        [[ -e "${arg%%::*}" ]] && have_path=1
    done
    targets=()
    ((have_path)) || targets=(test/)
    echo "run_tests: pytest in private netns (ROS_DOMAIN_ID=$ROS_DOMAIN_ID, discovery LOCALHOST)"
    set +e
    python -m pytest "${targets[@]}" -q "$@"
    rc=$?
    set -e
    rm -rf "$ROS_LOG_DIR"
    if ((rc == 5)); then
        echo "run_tests: error: pytest collected no tests" >&2
        rc=1
    fi
    exit "$rc"
fi

# ---- stage 1: set up, enter the namespace, then the HIL tier ---------------------------
bash "$REPO/scripts/setup_env.sh"
# shellcheck source=scripts/env.sh
source "$REPO/scripts/env.sh"

set +e
canfield_enter_netns "$SELF" "$@"
pytest_rc=$?
set -e
case "$pytest_rc" in
    0) pytest_result=PASS ;;
    97) pytest_result="REFUSED (no private network namespace)" ;;
    *) pytest_result="FAIL (exit $pytest_rc)" ;;
esac

hil_rc=0
hil_result=SKIPPED
HIL="$REPO/scripts/hil_tier.sh"
if [[ "${CANFIELD_RUN_HIL:-}" == 0 ]]; then
    hil_result="SKIPPED (CANFIELD_RUN_HIL=0)"
elif [[ ! -x "$HIL" ]]; then
    hil_result="SKIPPED (no executable scripts/hil_tier.sh)"
elif (($# > 0)) && [[ "${CANFIELD_RUN_HIL:-}" != 1 ]]; then
    hil_result="SKIPPED (pytest arguments given; CANFIELD_RUN_HIL=1 runs it)"
else
    echo "run_tests: HIL tier: $HIL"
    set +e
    "$HIL"
    hil_rc=$?
    set -e
    if ((hil_rc == 0)); then hil_result=PASS; else hil_result="FAIL (exit $hil_rc)"; fi
fi

overall=PASS
if ((pytest_rc != 0 || hil_rc != 0)); then overall=FAIL; fi
echo "run_tests: pytest $pytest_result; HIL tier $hil_result; overall $overall"
[[ "$overall" == PASS ]]
