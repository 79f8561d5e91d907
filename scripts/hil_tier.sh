#!/usr/bin/env bash
# Hardware-in-the-loop (HIL) test tier: runs test/hil on real SocketCAN.
#
#   scripts/hil_tier.sh [PYTEST_ARG...]
#
# - If this host has a usable vcan0 (it exists and a python-can socketcan bus
#   opens on it), the tests run here. When this shell may create network
#   namespaces and vcan devices, they run in a private one with its own lo and
#   vcan0 (so ROS nodes in the tests reach nothing but loopback); otherwise on
#   the host's vcan0 itself, where the project's conftest keeps ROS tests off.
# - Otherwise (this kernel has no SocketCAN) a User-Mode Linux guest with real
#   CAN/vcan modules is set up (scripts/uml/setup_uml.sh, cached) and the same
#   pytest runs inside it (scripts/uml/run_in_uml.sh). The guest's only network
#   is its own loopback and vcan0.
#
# Never skipped silently: if neither works, it exits non-zero saying why.
# A `candump -L vcan0` runs for the whole tier; its log is kept under out/hil/.
#
# Environment:
#   CANFIELD_HIL_PYTHON   interpreter (default: the repo's .venv/bin/python)
#   CANFIELD_HIL_FORCE_UML=1  use the UML guest even if the host has vcan0
set -uo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "$SCRIPT_DIR/.." && pwd)"
PY="${CANFIELD_HIL_PYTHON:-$REPO/.venv/bin/python}"
CHANNEL=vcan0

say() { printf 'hil_tier: %s\n' "$*" >&2; }
die() { printf 'hil_tier: FAILED: %s\n' "$*" >&2; exit 1; }

now_ms() { echo $(( $(date +%s%N) / 1000000 )); }

# ------------------------------------------------------------------------------
# --inner LOG [PYTEST_ARG...]: on a system whose vcan0 is up, run candump and
# pytest. Runs on the host, in a private netns, or as the UML guest's command.
# ------------------------------------------------------------------------------
run_inner() {
    local log="$1"; shift
    local dump_pid rc
    command -v candump >/dev/null 2>&1 || { say "candump not found (install can-utils)"; return 1; }
    ip link show "$CHANNEL" >/dev/null 2>&1 || { say "no $CHANNEL here"; return 1; }
    : > "$log"
    # -r: a 4 MiB receive buffer (SO_RCVBUFFORCE as root), so bursts while candump waits
    # on its log file (slow on the UML guest's hostfs, one CPU) are not dropped.
    candump -L -r 4194304 "$CHANNEL" > "$log" 2>/dev/null &
    dump_pid=$!
    # Wait until candump holds its CAN socket, so no test frame goes unlogged.
    local i
    for i in $(seq 1 100); do
        if ls -l "/proc/$dump_pid/fd" 2>/dev/null | grep -q 'socket:'; then break; fi
        kill -0 "$dump_pid" 2>/dev/null || { say "candump exited at start"; return 1; }
        sleep 0.05
    done
    sleep 0.1
    cd "$REPO" || return 1
    CANFIELD_HIL=1 CANFIELD_HIL_CANDUMP_LOG="$log" CANFIELD_CAN_CHANNEL="$CHANNEL" \
        ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        "$PY" -m pytest test/hil -q -p no:cacheprovider "$@"
    rc=$?
    kill -INT "$dump_pid" 2>/dev/null
    wait "$dump_pid" 2>/dev/null
    return "$rc"
}

# --netns LOG [PYTEST_ARG...]: inside a fresh network namespace, make lo and a
# private vcan0, then run_inner.
run_netns() {
    ip link set lo up || return 1
    ip route add 224.0.0.0/4 dev lo 2>/dev/null
    ip link add dev "$CHANNEL" type vcan || return 1
    ip link set up "$CHANNEL" || return 1
    export CANFIELD_NETNS=1
    run_inner "$@"
}

case "${1:-}" in
    --inner) shift; run_inner "$@"; exit $? ;;
    --netns) shift; run_netns "$@"; exit $? ;;
esac

# ------------------------------------------------------------------------------
# The tier.
# ------------------------------------------------------------------------------
T0="$(now_ms)"
[ -x "$PY" ] || die "python '$PY' not found: run scripts/setup_env.sh first (or set CANFIELD_HIL_PYTHON)"
"$PY" -c 'import can, pytest' 2>/dev/null || die "'$PY' lacks python-can or pytest: run scripts/setup_env.sh"

# The project's environment (RMW, ROS_LOG_DIR, PATH); the UML guest inherits it.
if [ -f "$REPO/scripts/env.sh" ]; then
    # shellcheck source=/dev/null
    . "$REPO/scripts/env.sh" || die "sourcing scripts/env.sh failed"
fi

OUT_DIR="$REPO/out/hil"
mkdir -p "$OUT_DIR" || die "cannot create $OUT_DIR"
LOG="$OUT_DIR/candump-$(date +%Y%m%dT%H%M%S)-$$.log"
# Keep the 20 newest logs.
ls -1t "$OUT_DIR"/candump-*.log 2>/dev/null | tail -n +20 | xargs -r rm -f

host_vcan_usable() {
    ip link show "$CHANNEL" >/dev/null 2>&1 || return 1
    "$PY" - "$CHANNEL" <<'PY' 2>/dev/null
import sys
import can
can.Bus(interface="socketcan", channel=sys.argv[1]).shutdown()
PY
}

# Can we make a private netns with its own vcan0? (vcan module loaded, rights.)
netns_vcan_possible() {
    command -v unshare >/dev/null 2>&1 || return 1
    local flags=(-n)
    [ "$(id -u)" -eq 0 ] || flags=(-r -n)
    unshare "${flags[@]}" sh -c "ip link add dev $CHANNEL type vcan" >/dev/null 2>&1
}

MODE=""
if [ "${CANFIELD_HIL_FORCE_UML:-0}" != 1 ] && host_vcan_usable; then
    if netns_vcan_possible; then MODE=netns; else MODE=host; fi
else
    MODE=uml
fi

RC=0
case "$MODE" in
    netns)
        say "host has SocketCAN: running test/hil in a private network namespace with its own $CHANNEL"
        flags=(-n); [ "$(id -u)" -eq 0 ] || flags=(-r -n)
        unshare "${flags[@]}" bash "$SCRIPT_DIR/hil_tier.sh" --netns "$LOG" "$@"
        RC=$?
        ;;
    host)
        say "host has SocketCAN: running test/hil on the host's $CHANNEL"
        run_inner "$LOG" "$@"
        RC=$?
        ;;
    uml)
        if [ "${CANFIELD_HIL_FORCE_UML:-0}" = 1 ]; then
            say "CANFIELD_HIL_FORCE_UML=1: using the User-Mode Linux guest"
        else
            say "no usable $CHANNEL on this host: using a User-Mode Linux guest with real SocketCAN"
        fi
        T_SETUP="$(now_ms)"
        bash "$SCRIPT_DIR/uml/setup_uml.sh" >/dev/null \
            || die "could not set up User-Mode Linux (see messages above); the HIL tier cannot run"
        say "UML setup/check took $(( $(now_ms) - T_SETUP )) ms"
        bash "$SCRIPT_DIR/uml/run_in_uml.sh" bash "$SCRIPT_DIR/hil_tier.sh" --inner "$LOG" "$@"
        RC=$?
        if [ "$RC" = 125 ]; then
            die "the User-Mode Linux guest did not boot or did not report (see messages above)"
        fi
        ;;
esac

FRAMES=0
[ -f "$LOG" ] && FRAMES="$(wc -l < "$LOG" | tr -d ' ')"
say "candump log: $LOG ($FRAMES frames on $CHANNEL)"
say "mode $MODE, total $(( $(now_ms) - T0 )) ms, pytest exit code $RC"
if [ "$RC" = 5 ]; then
    die "pytest collected no HIL tests"
fi
if [ "$RC" = 0 ] && [ "$FRAMES" = 0 ]; then
    die "tests passed but candump logged no frame: the capture did not work"
fi
[ "$RC" = 0 ] || die "HIL tests failed (pytest exit code $RC)"
say "passed"
exit 0
