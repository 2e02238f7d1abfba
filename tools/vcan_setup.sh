#!/usr/bin/env bash
# Set up a CAN interface for the rudder link (needs root and a kernel with SocketCAN).
#
#   tools/vcan_setup.sh              # virtual bus vcan0 (SITL, tests' vcan0 variants)
#   tools/vcan_setup.sh --can0 [BITRATE]   # real adapter can0, default 1 Mbit/s (ArduPilot/AP_Periph default)
#   tools/vcan_setup.sh --down       # remove vcan0
#
# Hosts without SocketCAN (errno 97 / "Unknown device type") use python-can's
# udp_multicast interface instead: {interface: udp_multicast, channel: "ff01::...", hop_limit: 0}.
set -euo pipefail

mode="${1:-vcan}"
case "$mode" in
  vcan|--vcan)
    modprobe vcan
    if ! ip link show vcan0 >/dev/null 2>&1; then
      ip link add dev vcan0 type vcan
    fi
    ip link set up vcan0
    ip -details link show vcan0
    ;;
  --can0)
    bitrate="${2:-1000000}"
    ip link set can0 down 2>/dev/null || true
    # restart-ms: recover automatically from bus-off after 100 ms
    ip link set can0 type can bitrate "$bitrate" restart-ms 100
    ip link set up can0
    ip -details link show can0
    ;;
  --down)
    ip link del dev vcan0 2>/dev/null || true
    ;;
  *)
    echo "usage: $0 [--vcan | --can0 [BITRATE] | --down]" >&2
    exit 2
    ;;
esac
