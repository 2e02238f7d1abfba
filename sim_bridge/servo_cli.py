"""`sim-bridge servo`: run a standalone simulated DroneCAN rudder servo node.

    sim-bridge servo --can-interface udp_multicast --can-channel ff01::6472:6f6e:6563:616e \\
        --can-port 43200 --vessel configs/vessels/NAME.yaml [--actuator-id 0] [--node-id 20]
    python -m sim_bridge.servo_cli --can-interface ... (same options, no subcommand word)

Runs until SIGINT/SIGTERM (or --duration-s), then prints its counters as one JSON line
on stdout (tests read them).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import signal
import sys
import threading
from typing import Any

from autopilot.clock import MonotonicClock
from autopilot.configio import ConfigError, load_dataclass
from autopilot.dronecan_wire import CanBusError, open_can_bus
from autopilot.types import ServoLimits
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig

log = logging.getLogger(__name__)
_NODE = CanServoNodeConfig()       # the node's defaults are the options' defaults


def add_servo_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the servo command's options to a parser."""
    p.add_argument("--can-interface", required=True,
                   choices=["socketcan", "udp_multicast", "virtual"])
    p.add_argument("--can-channel", required=True,
                   help="can0/vcan0, or an IPv6 interface-local group ff01::... (udp_multicast)")
    p.add_argument("--can-port", type=int, default=None, help="UDP port (udp_multicast)")
    p.add_argument("--can-hop-limit", type=int, default=0)
    p.add_argument("--can-log", default=None, help="CAN log file (.asc or .blf)")
    p.add_argument("--vessel", required=True, help="vessel YAML; its servo: section is used")
    p.add_argument("--actuator-id", type=int, default=_NODE.actuator_id)
    p.add_argument("--node-id", type=int, default=_NODE.node_id)
    p.add_argument("--autopilot-node-id", type=int, default=_NODE.autopilot_node_id,
                   help="accept commands only from this node (0: any)")
    p.add_argument("--status-rate-hz", type=float, default=_NODE.status_rate_hz)
    p.add_argument("--command-timeout-s", type=float, default=_NODE.command_timeout_s)
    p.add_argument("--on-command-loss", choices=["hold", "centre"], default=_NODE.on_command_loss,
                   help="after the command timeout: keep the angle (steering gears) or go amidships")
    p.add_argument("--starboard-negative", action="store_true",
                   help="wire convention: positive angle = port rudder")
    p.add_argument("--fault", choices=["none", "stuck", "slow", "silent"], default="none")
    p.add_argument("--fault-after-s", type=float, default=0.0)
    p.add_argument("--duration-s", type=float, default=None)
    p.add_argument("--log-level", default="WARNING")
    return p


def register_servo(subparsers: Any) -> argparse.ArgumentParser:
    """Register `servo` on an argparse subparsers object (sim_bridge/cli.py registry)."""
    p = subparsers.add_parser("servo", help="simulated DroneCAN rudder servo node")
    add_servo_arguments(p)
    p.set_defaults(func=run_servo)
    return p


def run_servo(args: argparse.Namespace) -> int:
    """Run the node until a signal or --duration-s; returns the exit code."""
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        limits = load_dataclass(ServoLimits, args.vessel, "servo")
        cfg = CanServoNodeConfig(
            node_id=args.node_id,
            autopilot_node_id=args.autopilot_node_id or None,
            actuator_id=args.actuator_id,
            status_rate_hz=args.status_rate_hz,
            command_timeout_s=args.command_timeout_s,
            on_command_loss=args.on_command_loss,
            starboard_positive=not args.starboard_negative,
            fault=args.fault,
            fault_after_s=args.fault_after_s)
        bus = open_can_bus(args.can_interface, args.can_channel, args.can_port,
                           args.can_hop_limit, args.can_log)
    except (ConfigError, CanBusError) as err:
        print(f"sim-bridge servo: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    with CanServoNode(bus, cfg, limits) as node:
        node.run(MonotonicClock(), stop, args.duration_s)
        out = dataclasses.asdict(node.stats)
        out["angle_deg"] = math.degrees(node.angle_rad)
    print(json.dumps(out), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point for `python -m sim_bridge.servo_cli`."""
    p = add_servo_arguments(argparse.ArgumentParser(
        prog="sim-bridge servo", description="simulated DroneCAN rudder servo node"))
    return run_servo(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
