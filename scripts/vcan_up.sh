#!/usr/bin/env bash
# Bring up a virtual SocketCAN interface on a normal Linux host (idempotent).
#
#   sudo scripts/vcan_up.sh [IFACE]     # IFACE defaults to vcan0
#
# Needs root (or CAP_NET_ADMIN and the vcan module already loaded). On a host
# whose kernel has no CAN support use scripts/hil_tier.sh, which falls back to
# a User-Mode Linux guest (docs/hil.md).
set -euo pipefail

IFACE="${1:-vcan0}"
say() { printf 'vcan_up: %s\n' "$*"; }
die() { printf 'vcan_up: error: %s\n' "$*" >&2; exit 1; }

command -v ip >/dev/null 2>&1 || die "'ip' not found (install iproute2)"

if [ ! -d /sys/module/vcan ]; then
    [ "$(id -u)" -eq 0 ] || die "the vcan module is not loaded and loading it needs root"
    command -v modprobe >/dev/null 2>&1 || die "'modprobe' not found (install kmod)"
    modprobe vcan || die "modprobe vcan failed: this kernel has no vcan (CONFIG_CAN_VCAN)"
    say "loaded kernel module vcan"
else
    say "kernel module vcan already loaded"
fi

if ip link show dev "$IFACE" >/dev/null 2>&1; then
    say "$IFACE already exists"
else
    ip link add dev "$IFACE" type vcan || die "ip link add dev $IFACE type vcan failed"
    say "created $IFACE"
fi

if ip link show dev "$IFACE" | grep -q '[<,]UP[,>]'; then
    say "$IFACE already up"
else
    ip link set up "$IFACE" || die "ip link set up $IFACE failed"
    say "brought $IFACE up"
fi
ip -details link show dev "$IFACE"
