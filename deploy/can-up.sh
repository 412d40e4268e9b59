#!/bin/sh
# Bring up a SocketCAN interface for hilnav at a bit rate.
#   deploy/can-up.sh can0 1000000            # a real adapter (PEAK, candleLight/gs_usb, …)
#   deploy/can-up.sh can0 500000 2000000     # CAN FD: nominal and data bit rates
#   deploy/can-up.sh vcan0                   # a virtual bus (kernel module vcan), no bit rate
# Needs root (or CAP_NET_ADMIN). Exit status non-zero with a message when something is missing.
set -eu
IFACE=${1:?usage: can-up.sh IFACE [BITRATE [DBITRATE]]}
BITRATE=${2:-1000000}
DBITRATE=${3:-}
TXQ=${CAN_TXQUEUELEN:-1000}

case "$IFACE" in
vcan*)
    modprobe vcan 2>/dev/null || true
    if ! ip link show "$IFACE" >/dev/null 2>&1; then
        ip link add dev "$IFACE" type vcan || { echo "can-up: cannot create $IFACE (no vcan module?)" >&2; exit 1; }
    fi
    ip link set "$IFACE" txqueuelen "$TXQ"
    ip link set "$IFACE" up
    ;;
*)
    ip link show "$IFACE" >/dev/null 2>&1 || { echo "can-up: no interface $IFACE (adapter plugged in? driver loaded?)" >&2; exit 1; }
    ip link set "$IFACE" down
    if [ -n "$DBITRATE" ]; then
        ip link set "$IFACE" type can bitrate "$BITRATE" dbitrate "$DBITRATE" fd on restart-ms 100
    else
        ip link set "$IFACE" type can bitrate "$BITRATE" restart-ms 100
    fi
    ip link set "$IFACE" txqueuelen "$TXQ"
    ip link set "$IFACE" up
    ;;
esac
ip -details link show "$IFACE" | sed -n '1,3p'
